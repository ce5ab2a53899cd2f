//! RADIATE timestamp files: one line per frame,
//! `Frame: 000001 Time: 1574859771.744660272`.

use super::ReadError;
use std::path::Path;

/// One line of a timestamp file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stamp {
    /// Frame index (the file name's `%06d`).
    pub index: u32,
    /// Unix time, nanoseconds.
    pub time_ns: u64,
}

/// Parses a timestamp `seconds.fraction` into Unix nanoseconds. The fraction
/// is a nanosecond count printed without zero padding (as ROS prints
/// `sec.nsec`), so it is left-padded to nine digits: `.5` is 5 ns. Real
/// RADIATE files always print nine digits, where both readings agree.
///
/// ```
/// use ecofusion_radiate::parse_time_ns;
/// assert_eq!(parse_time_ns("1574859771.744660272"), Some(1_574_859_771_744_660_272));
/// assert_eq!(parse_time_ns("10.5"), Some(10_000_000_005));
/// assert_eq!(parse_time_ns("12"), Some(12_000_000_000));
/// assert_eq!(parse_time_ns("1.1234567890"), None);
/// ```
pub fn parse_time_ns(s: &str) -> Option<u64> {
    let (sec, frac) = match s.split_once('.') {
        Some((a, b)) => (a, b),
        None => (s, "0"),
    };
    if sec.is_empty() || !sec.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    if frac.is_empty() || frac.len() > 9 || !frac.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let sec: u64 = sec.parse().ok()?;
    let ns: u64 = frac.parse().ok()?;
    sec.checked_mul(1_000_000_000)?.checked_add(ns)
}

/// Formats Unix nanoseconds the way RADIATE writes them (nine fraction digits).
///
/// ```
/// use ecofusion_radiate::{format_time_ns, parse_time_ns};
/// let t = 1_574_859_771_000_000_005;
/// assert_eq!(format_time_ns(t), "1574859771.000000005");
/// assert_eq!(parse_time_ns(&format_time_ns(t)), Some(t));
/// ```
pub fn format_time_ns(t: u64) -> String {
    format!("{}.{:09}", t / 1_000_000_000, t % 1_000_000_000)
}

/// Parses the text of a timestamp file. Blank lines are skipped; anything
/// else that is not `Frame: <digits> Time: <sec>.<frac>` is an error naming
/// the line.
pub fn parse_timestamps(path: &Path, text: &str) -> Result<Vec<Stamp>, ReadError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let mut words = line.split_whitespace();
        let bad = |what: &str| {
            ReadError::line(
                path,
                line_no,
                format!("{what} in `{line}` (expected `Frame: 000001 Time: 1574859771.744660272`)"),
            )
        };
        if words.next() != Some("Frame:") {
            return Err(bad("no `Frame:`"));
        }
        let index = words.next().and_then(|w| w.parse::<u32>().ok()).ok_or_else(|| bad("bad frame number"))?;
        if words.next() != Some("Time:") {
            return Err(bad("no `Time:`"));
        }
        let time_ns = words.next().and_then(parse_time_ns).ok_or_else(|| bad("bad time"))?;
        if words.next().is_some() {
            return Err(bad("trailing text"));
        }
        out.push(Stamp { index, time_ns });
    }
    Ok(out)
}

/// Reads and parses a timestamp file.
pub fn read_timestamps(path: &Path) -> Result<Vec<Stamp>, ReadError> {
    let text = std::fs::read_to_string(path).map_err(|e| ReadError::io(path, e))?;
    parse_timestamps(path, &text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_lines_and_names_bad_ones() {
        let p = Path::new("x/zed_left.txt");
        let ok =
            parse_timestamps(p, "Frame: 000001 Time: 1574859771.744660272\n\nFrame: 000002 Time: 1574859771.811\n")
                .unwrap();
        assert_eq!(ok.len(), 2);
        assert_eq!(ok[1], Stamp { index: 2, time_ns: 1_574_859_771_000_000_811 });
        let err = parse_timestamps(p, "Frame: 000001 Time: 1.0\nFrame: 00x002 Time: 2.0\n").unwrap_err();
        assert_eq!(err.line_number(), Some(2));
        assert!(err.to_string().starts_with("x/zed_left.txt:2:"), "{err}");
        assert!(parse_timestamps(p, "Frame: 1 Time: -3.0").is_err());
        assert!(parse_timestamps(p, "Frame: 1 Time: 3.0 extra").is_err());
    }
}
