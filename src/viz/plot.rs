//! `hnet plot`: a run's JSON-lines log as a PNG of the training loss and the validation metrics
//! over steps, drawn with the built-in canvas and fonts (no Python, no system fonts).
use super::draw::{text_width, Canvas, TextSize};
use anyhow::{bail, Context, Result};
use std::path::Path;

/// Training loss per step and validation (abs_rel, a1) per validation pass, read from metrics.jsonl;
/// `network_abs_rel` is the validation with `--network-only`, where the run logged one.
#[derive(Debug, Default)]
pub struct RunLog {
    pub loss: Vec<(f64, f64)>,
    pub abs_rel: Vec<(f64, f64)>,
    pub a1: Vec<(f64, f64)>,
    pub network_abs_rel: Vec<(f64, f64)>,
}

pub fn read_log(path: &Path) -> Result<RunLog> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut log = RunLog::default();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let v: serde_json::Value =
            serde_json::from_str(line).with_context(|| format!("{} line {}: not JSON", path.display(), i + 1))?;
        let step = v["step"].as_f64().with_context(|| format!("{} line {}: no `step`", path.display(), i + 1))?;
        if let Some(l) = v["loss"].as_f64() {
            log.loss.push((step, l));
        }
        if let (Some(a), Some(b)) = (v["val"]["abs_rel"].as_f64(), v["val"]["a1"].as_f64()) {
            log.abs_rel.push((step, a));
            log.a1.push((step, b));
        }
        if let Some(a) = v["val_network_only"]["abs_rel"].as_f64() {
            log.network_abs_rel.push((step, a));
        }
    }
    if log.loss.is_empty() {
        bail!("{} has no training steps to plot", path.display());
    }
    Ok(log)
}

/// Moving average over `k` points (the curve people read a noisy loss by).
fn smooth(points: &[(f64, f64)], k: usize) -> Vec<(f64, f64)> {
    (0..points.len())
        .map(|i| {
            let lo = i.saturating_sub(k / 2);
            let hi = (i + k / 2 + 1).min(points.len());
            let mean = points[lo..hi].iter().map(|p| p.1).sum::<f64>() / (hi - lo) as f64;
            (points[i].0, mean)
        })
        .collect()
}

struct Panel {
    x0: i64,
    y0: i64,
    w: i64,
    h: i64,
    xr: (f64, f64),
    yr: (f64, f64),
}

impl Panel {
    fn map(&self, x: f64, y: f64) -> (f64, f64) {
        let fx = (x - self.xr.0) / (self.xr.1 - self.xr.0).max(1e-12);
        let fy = (y - self.yr.0) / (self.yr.1 - self.yr.0).max(1e-12);
        (self.x0 as f64 + fx * self.w as f64, (self.y0 + self.h) as f64 - fy * self.h as f64)
    }

    fn axes(&self, c: &mut Canvas, title: &str) {
        let grey = [0.6, 0.6, 0.6];
        c.line(self.x0 as f64, self.y0 as f64, self.x0 as f64, (self.y0 + self.h) as f64, grey, 1);
        c.line(
            self.x0 as f64,
            (self.y0 + self.h) as f64,
            (self.x0 + self.w) as f64,
            (self.y0 + self.h) as f64,
            grey,
            1,
        );
        c.text(self.x0, self.y0 - 24, title, TextSize::Title, [0.1, 0.1, 0.1]);
        for t in 0..=4 {
            let f = t as f64 / 4.0;
            let yv = self.yr.0 + f * (self.yr.1 - self.yr.0);
            let (_, py) = self.map(self.xr.0, yv);
            let label = format!("{yv:.3}");
            c.text(
                self.x0 - text_width(&label, TextSize::Label) - 4,
                py as i64 - 5,
                &label,
                TextSize::Label,
                [0.2, 0.2, 0.2],
            );
            c.line(self.x0 as f64 - 3.0, py, self.x0 as f64, py, grey, 1);
            let xv = self.xr.0 + f * (self.xr.1 - self.xr.0);
            let (px, _) = self.map(xv, self.yr.0);
            let label = format!("{xv:.0}");
            c.text(
                px as i64 - text_width(&label, TextSize::Label) / 2,
                self.y0 + self.h + 6,
                &label,
                TextSize::Label,
                [0.2, 0.2, 0.2],
            );
        }
    }

    fn curve(&self, c: &mut Canvas, pts: &[(f64, f64)], colour: [f32; 3], thick: i64) {
        for w in pts.windows(2) {
            let (a, b) = (self.map(w[0].0, w[0].1), self.map(w[1].0, w[1].1));
            c.line(a.0, a.1, b.0, b.1, colour, thick);
        }
        if pts.len() == 1 {
            let (x, y) = self.map(pts[0].0, pts[0].1);
            c.rect(x as i64 - 2, y as i64 - 2, x as i64 + 2, y as i64 + 2, colour);
        }
    }
}

fn range(points: &[(f64, f64)]) -> (f64, f64) {
    let lo = points.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let hi = points.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    if (hi - lo).abs() < 1e-12 {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo, hi)
    }
}

/// The network-only abs_rel curve's colour.
const NETWORK_ONLY_COLOUR: [f32; 3] = [0.95, 0.6, 0.1];

/// Draws the log as an RGB canvas (960 px wide; a second panel when there is validation).
pub fn plot(log: &RunLog) -> Canvas {
    let has_val = !log.abs_rel.is_empty();
    let height = if has_val { 620 } else { 330 };
    let mut c = Canvas::new(960, height, [1.0, 1.0, 1.0]);
    let steps = (log.loss.first().map_or(0.0, |p| p.0 - 1.0), log.loss.last().map_or(1.0, |p| p.0));
    let p = Panel { x0: 80, y0: 40, w: 840, h: 240, xr: steps, yr: range(&log.loss) };
    p.axes(&mut c, "Training loss (light: per step, dark: moving average)");
    p.curve(&mut c, &log.loss, [0.75, 0.8, 0.95], 1);
    p.curve(&mut c, &smooth(&log.loss, 15), [0.1, 0.2, 0.7], 2);
    if has_val {
        let all: Vec<(f64, f64)> = log.abs_rel.iter().chain(&log.a1).chain(&log.network_abs_rel).copied().collect();
        let (lo, hi) = range(&all);
        let v = Panel { x0: 80, y0: 340, w: 840, h: 240, xr: steps, yr: (lo.min(0.0), hi.max(1.0)) };
        let title = match log.network_abs_rel.is_empty() {
            true => "Validation: abs_rel (red), a1 = share within 1.25x (green)",
            false => "Validation: abs_rel (red; orange: network only), a1 = share within 1.25x (green)",
        };
        v.axes(&mut c, title);
        v.curve(&mut c, &log.network_abs_rel, NETWORK_ONLY_COLOUR, 2);
        v.curve(&mut c, &log.abs_rel, [0.85, 0.15, 0.1], 2);
        v.curve(&mut c, &log.a1, [0.1, 0.6, 0.2], 2);
    }
    c.text(900, height as i64 - 16, "step", TextSize::Label, [0.2, 0.2, 0.2]);
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_steps_and_validation_and_rejects_empty_logs() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("metrics.jsonl");
        std::fs::write(
            &p,
            "{\"step\":1,\"loss\":0.5}\n{\"step\":2,\"loss\":0.3}\n{\"step\":2,\"val\":{\"abs_rel\":0.2,\"a1\":0.7}}\n",
        )
        .unwrap();
        let log = read_log(&p).unwrap();
        assert_eq!(log.loss, vec![(1.0, 0.5), (2.0, 0.3)]);
        assert_eq!((log.abs_rel.len(), log.a1[0].1), (1, 0.7));
        let img = plot(&log);
        assert_eq!((img.width, img.height), (960, 620));
        // The dark loss curve is drawn: some pixel is the curve's colour.
        assert!(img.data.chunks(3).any(|px| px == [0.1, 0.2, 0.7]));
        assert!(log.network_abs_rel.is_empty());
        assert!(!img.data.chunks(3).any(|px| px == NETWORK_ONLY_COLOUR), "no network-only curve without its log");
        std::fs::write(
            &p,
            "{\"step\":1,\"loss\":0.5}\n{\"step\":1,\"val\":{\"abs_rel\":0.2,\"a1\":0.7},\"val_network_only\":{\"abs_rel\":0.3,\"a1\":0.6}}\n{\"step\":2,\"loss\":0.3}\n{\"step\":2,\"val\":{\"abs_rel\":0.1,\"a1\":0.8},\"val_network_only\":{\"abs_rel\":0.25,\"a1\":0.65}}\n",
        )
        .unwrap();
        let log = read_log(&p).unwrap();
        assert_eq!(log.network_abs_rel, vec![(1.0, 0.3), (2.0, 0.25)]);
        assert!(plot(&log).data.chunks(3).any(|px| px == NETWORK_ONLY_COLOUR), "the network-only curve is drawn");
        std::fs::write(&p, "{\"step\":1}\n").unwrap();
        assert!(format!("{:#}", read_log(&p).unwrap_err()).contains("no training steps"));
        std::fs::write(&p, "garbage\n").unwrap();
        assert!(format!("{:#}", read_log(&p).unwrap_err()).contains("line 1"));
    }
}
