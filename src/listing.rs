//! Long lists of names (files, tensors) cut short for a log line or an error message.

/// The first five of `names`, with "…" when there are more.
pub fn some_of(names: &[String]) -> String {
    let shown = names[..names.len().min(5)].join(", ");
    if names.len() > 5 {
        format!("{shown}, …")
    } else {
        shown
    }
}

#[cfg(test)]
mod tests {
    use super::some_of;

    #[test]
    fn shows_five_names_and_marks_the_rest() {
        let names: Vec<String> = (0..7).map(|i| format!("n{i}")).collect();
        assert_eq!(some_of(&names[..2]), "n0, n1");
        assert_eq!(some_of(&names[..5]), "n0, n1, n2, n3, n4");
        assert_eq!(some_of(&names), "n0, n1, n2, n3, n4, …");
    }
}
