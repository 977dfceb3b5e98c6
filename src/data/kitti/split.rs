//! KITTI split files (`<date>/<drive>_sync <frame> <l|r>`, one frame a line) and the community's
//! standard lists (Eigen et al. 2014 test, Zhou et al. 2017 train/val, ...) embedded in the binary.
use anyhow::{bail, Context, Result};
use std::path::Path;

/// Which rectified camera a split line names as the target view.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// `l`: camera 2 (`image_02`), the left colour camera.
    Left,
    /// `r`: camera 3 (`image_03`), the right colour camera.
    Right,
}

impl Side {
    /// KITTI camera index of this side (2 or 3).
    pub fn camera(self) -> u8 {
        match self {
            Side::Left => 2,
            Side::Right => 3,
        }
    }
    /// The other camera of the stereo pair.
    pub fn other(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }
}

/// One line of a split file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SplitEntry {
    /// Drive folder relative to the root, e.g. `2011_09_26/2011_09_26_drive_0002_sync`.
    pub folder: String,
    /// Capture date (the folder's first component), which selects the calibration files.
    pub date: String,
    /// Frame number (files are named with it zero-padded to 10 digits).
    pub frame: u32,
    pub side: Side,
}

impl SplitEntry {
    /// `NNNNNNNNNN`, the frame's file stem.
    pub fn stem(&self) -> String {
        format!("{:010}", self.frame)
    }
    /// A readable name, e.g. `2011_09_26/2011_09_26_drive_0002_sync 0000000069 l`.
    pub fn name(&self) -> String {
        let s = match self.side {
            Side::Left => "l",
            Side::Right => "r",
        };
        format!("{} {} {s}", self.folder, self.stem())
    }
}

/// Embedded standard splits: (name, file text). `eigen`/`eigen_benchmark` are test lists,
/// `eigen_zhou`/`eigen_full` training lists with `_val` validation lists.
pub const BUILTIN_SPLITS: [(&str, &str); 6] = [
    ("eigen", include_str!("../../../splits/eigen/test_files.txt")),
    ("eigen_benchmark", include_str!("../../../splits/eigen_benchmark/test_files.txt")),
    ("eigen_zhou", include_str!("../../../splits/eigen_zhou/train_files.txt")),
    ("eigen_zhou_val", include_str!("../../../splits/eigen_zhou/val_files.txt")),
    ("eigen_full", include_str!("../../../splits/eigen_full/train_files.txt")),
    ("eigen_full_val", include_str!("../../../splits/eigen_full/val_files.txt")),
];

/// The text of a built-in split by name.
pub fn builtin_split(name: &str) -> Option<&'static str> {
    BUILTIN_SPLITS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// Parses split text; `source` names it in errors. Frames may be zero-padded or not; blank lines
/// are skipped; the side defaults to `l` when a line has only two fields.
pub fn parse_split(text: &str, source: &str) -> Result<Vec<SplitEntry>> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() < 2 || fields.len() > 3 {
            bail!("{source} line {}: expected `<date>/<drive> <frame> <l|r>`, got {line:?}", i + 1);
        }
        let folder = fields[0].trim_end_matches('/').to_string();
        let date = folder.split('/').next().unwrap_or_default().to_string();
        if !folder.contains('/') || date.is_empty() {
            bail!("{source} line {}: folder {:?} is not `<date>/<drive>`", i + 1, fields[0]);
        }
        let frame: u32 = fields[1]
            .parse()
            .with_context(|| format!("{source} line {}: frame {:?} is not a number", i + 1, fields[1]))?;
        let side = match fields.get(2).copied().unwrap_or("l") {
            "l" => Side::Left,
            "r" => Side::Right,
            other => bail!("{source} line {}: side {other:?} is neither `l` nor `r`", i + 1),
        };
        out.push(SplitEntry { folder, date, frame, side });
    }
    if out.is_empty() {
        bail!("{source} lists no frames");
    }
    Ok(out)
}

/// A built-in split name or a path to a split file.
pub fn load_split(name_or_path: &str) -> Result<Vec<SplitEntry>> {
    if let Some(text) = builtin_split(name_or_path) {
        return parse_split(text, &format!("built-in split {name_or_path}"));
    }
    let path = Path::new(name_or_path);
    if !path.is_file() {
        let names: Vec<&str> = BUILTIN_SPLITS.iter().map(|(n, _)| *n).collect();
        bail!("split {name_or_path:?} is neither a built-in split ({}) nor a file", names.join(", "));
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read split file {}", path.display()))?;
    parse_split(&text, &format!("split file {}", path.display()))
}

/// FNV-1a over the entries' names: a fingerprint that ties a ground-truth cache to its split.
pub fn fingerprint(entries: &[SplitEntry]) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    for e in entries {
        for b in e.name().bytes().chain(std::iter::once(b'\n')) {
            h ^= b as u64;
            h = h.wrapping_mul(0x100000001b3);
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padded_and_unpadded_frames_parse_alike() {
        let a = parse_split("2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n", "a").unwrap();
        let b = parse_split("2011_09_26/2011_09_26_drive_0002_sync 69 l\n\n", "b").unwrap();
        assert_eq!(a, b);
        assert_eq!(a[0].frame, 69);
        assert_eq!(a[0].date, "2011_09_26");
        assert_eq!(a[0].stem(), "0000000069");
        let r = parse_split("2011_09_29/2011_09_29_drive_0026_sync 1 r", "c").unwrap();
        assert_eq!(r[0].side, Side::Right);
        assert_eq!(r[0].side.other().camera(), 2);
    }

    #[test]
    fn builtin_splits_have_their_published_sizes() {
        assert_eq!(load_split("eigen").unwrap().len(), 697);
        assert_eq!(load_split("eigen_benchmark").unwrap().len(), 652);
        assert_eq!(load_split("eigen_zhou").unwrap().len(), 39810);
        assert_eq!(load_split("eigen_zhou_val").unwrap().len(), 4424);
        assert_eq!(load_split("eigen_full").unwrap().len(), 45200);
        assert!(load_split("eigen").unwrap().iter().all(|e| e.side == Side::Left));
    }

    #[test]
    fn bad_lines_name_source_and_line() {
        let err = parse_split("2011_09_26/x 5 l\n2011_09_26/x five l\n", "my.txt").unwrap_err();
        let msg = format!("{err:#}");
        assert!(msg.contains("my.txt line 2"), "{msg}");
        let err = parse_split("2011_09_26/x 5 q\n", "s").unwrap_err();
        assert!(format!("{err:#}").contains("side"));
        assert!(load_split("/no/such/split.txt").is_err());
        assert!(parse_split("\n\n", "empty").is_err());
    }

    #[test]
    fn fingerprint_changes_with_content() {
        let a = parse_split("d/x 1 l\nd/x 2 l", "a").unwrap();
        let b = parse_split("d/x 1 l\nd/x 3 l", "b").unwrap();
        assert_ne!(fingerprint(&a), fingerprint(&b));
        assert_eq!(fingerprint(&a), fingerprint(&a.clone()));
    }
}
