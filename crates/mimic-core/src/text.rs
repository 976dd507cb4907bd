//! Words for the messages people read.

/// `n` and the noun, singular for one: `count(1, "episode")` is "1 episode", `count(3, "episode")`
/// "3 episodes". Nouns whose plural is not `+s` are not needed yet.
pub fn count(n: usize, noun: &str) -> String {
    if n == 1 { format!("1 {noun}") } else { format!("{n} {noun}s") }
}

/// The operating system's reason for an I/O error in words, without the Rust wrapper or the
/// error number: "no space left on device", "permission denied".
pub fn io_reason(e: &std::io::Error) -> String {
    let text = match e.raw_os_error() {
        // `Display` of an OS error reads "No space left on device (os error 28)".
        Some(code) => std::io::Error::from_raw_os_error(code).to_string().replace(&format!(" (os error {code})"), ""),
        None => e.to_string(),
    };
    let mut chars = text.chars();
    match chars.next() {
        Some(c) => c.to_lowercase().chain(chars).collect(),
        None => text,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn singular_and_plural() {
        assert_eq!(count(0, "episode"), "0 episodes");
        assert_eq!(count(1, "episode"), "1 episode");
        assert_eq!(count(400, "row"), "400 rows");
    }

    #[test]
    fn os_reasons_in_words() {
        assert_eq!(io_reason(&std::io::Error::from_raw_os_error(28)), "no space left on device");
        assert_eq!(io_reason(&std::io::Error::from_raw_os_error(13)), "permission denied");
        let custom = std::io::Error::other("Something odd");
        assert_eq!(io_reason(&custom), "something odd");
    }
}
