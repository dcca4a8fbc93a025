//! What a file starts with, in words: the part of an error about a file of
//! the wrong kind (a photo given as a recording, random bytes given as a
//! configuration) that lets a person see at once what the file is instead.
//!
//! One function for every command and process that reads a file, so the
//! camera's images, the recorder's MCAP files, the CSV files and the
//! configuration all say it the same way.

/// How many bytes of the file are shown.
pub const SHOWN: usize = 8;

/// `the file is empty`, `it starts with the text "…"` when its first
/// [`SHOWN`] bytes are printable ASCII, or `it starts with the bytes 89 50 …`
/// in hex otherwise.
pub fn describe(bytes: &[u8]) -> String {
    if bytes.is_empty() {
        return "the file is empty".into();
    }
    let head = &bytes[..bytes.len().min(SHOWN)];
    if head
        .iter()
        .all(|b| b.is_ascii_graphic() || b.is_ascii_whitespace())
    {
        format!(
            "it starts with the text {:?}",
            String::from_utf8_lossy(head)
        )
    } else {
        let hex: Vec<String> = head.iter().map(|b| format!("{b:02x}")).collect();
        format!("it starts with the bytes {}", hex.join(" "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_quoted_bytes_are_hex_and_an_empty_file_says_so() {
        assert_eq!(describe(b""), "the file is empty");
        assert_eq!(
            describe(b"[camera]\nroi = \"auto\"\n"),
            "it starts with the text \"[camera]\""
        );
        assert_eq!(describe(b"ab"), "it starts with the text \"ab\"");
        assert_eq!(
            describe(b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR"),
            "it starts with the bytes 89 50 4e 47 0d 0a 1a 0a"
        );
        // Non-ASCII text is shown as bytes: a cut UTF-8 character would
        // otherwise print as a replacement character.
        assert_eq!(describe("é".as_bytes()), "it starts with the bytes c3 a9");
    }
}
