//! Progress bars on standard error for long loops over frames, pairs or steps; indicatif draws
//! them only on a terminal, so logs and CI output stay clean.
use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `len` `items` (e.g. "pairs"), labelled `verb` (e.g. "predicting"), with the
/// elapsed time and an estimate of what is left (`set_length` can give the length later).
pub fn counting_bar(verb: &str, len: usize, items: &str) -> ProgressBar {
    let bar = ProgressBar::new(len as u64);
    let template = format!("{verb} [{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}} {items}, {{eta}} left");
    bar.set_style(ProgressStyle::with_template(&template).expect("a valid template"));
    bar
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_bar_counts_what_it_was_given() {
        // Building the style panics on a bad template, so this also checks the template.
        let bar = super::counting_bar("projecting scans", 10, "frames");
        assert_eq!(bar.length(), Some(10));
        bar.inc(3);
        assert_eq!(bar.position(), 3);
    }
}
