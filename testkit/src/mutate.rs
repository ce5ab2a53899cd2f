//! Byte-level edits for property tests of decoders: a valid input (a frame,
//! a manifest, a timestamp file) with a few bytes flipped, inserted, deleted
//! or cut off is the bad input a decoder meets in the field.

use proptest::prelude::*;

/// One edit of a byte string. Positions are reduced modulo the string's
/// length when applied, so any `usize` is a valid position.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Edit {
    /// XOR the byte at the position with the value (made odd, so it changes).
    Flip(usize, u8),
    /// Insert a byte before the position (the end included).
    Insert(usize, u8),
    /// Remove up to this many bytes from the position.
    Delete(usize, usize),
    /// Cut the string at the position.
    Truncate(usize),
}

/// Any one [`Edit`] (deletions of 1 to 63 bytes).
///
/// ```
/// use ecofusion_testkit::mutate::{edit, mutate};
/// use proptest::prelude::*;
///
/// proptest!(|(edits in prop::collection::vec(edit(), 1..4))| {
///     let bytes = mutate(b"{\"format_version\": 3}", &edits);
///     // a decoder under test must give a value or a typed error here
///     let _ = std::str::from_utf8(&bytes);
/// });
/// ```
pub fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Flip(i, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Insert(i, b)),
        (any::<usize>(), 1usize..64).prop_map(|(i, n)| Edit::Delete(i, n)),
        any::<usize>().prop_map(Edit::Truncate),
    ]
}

/// `base` with `edits` applied in order (an edit of an empty string that
/// needs a byte is skipped).
///
/// ```
/// use ecofusion_testkit::mutate::{Edit, mutate};
///
/// assert_eq!(mutate(b"abc", &[Edit::Delete(1, 1), Edit::Insert(2, b'!')]), b"ac!");
/// assert_eq!(mutate(b"", &[Edit::Flip(0, 1)]), b"");
/// ```
pub fn mutate(base: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut v = base.to_vec();
    for e in edits {
        let n = v.len().max(1);
        match *e {
            Edit::Flip(i, b) if !v.is_empty() => {
                let i = i % n;
                v[i] ^= b | 1;
            }
            Edit::Insert(i, b) => v.insert(i % (v.len() + 1), b),
            Edit::Delete(i, k) if !v.is_empty() => {
                let i = i % n;
                let end = (i + k).min(v.len());
                v.drain(i..end);
            }
            Edit::Truncate(i) => v.truncate(i % (v.len() + 1)),
            _ => {}
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_edit_changes_what_it_names() {
        assert_eq!(mutate(b"abc", &[Edit::Flip(4, 2)]), [b'a', b'b' ^ 3, b'c']);
        assert_eq!(mutate(b"abc", &[Edit::Insert(0, b'x')]), b"xabc");
        assert_eq!(mutate(b"abcdef", &[Edit::Delete(4, 10)]), b"abcd");
        assert_eq!(mutate(b"abcdef", &[Edit::Truncate(2)]), b"ab");
        assert_eq!(mutate(b"", &[Edit::Delete(0, 3), Edit::Truncate(5)]), b"");
    }

    proptest! {
        #[test]
        fn a_flip_always_changes_one_byte(base in prop::collection::vec(any::<u8>(), 1..64), i: usize, b: u8) {
            let out = mutate(&base, &[Edit::Flip(i, b)]);
            prop_assert_eq!(out.len(), base.len());
            prop_assert_eq!(out.iter().zip(&base).filter(|(x, y)| x != y).count(), 1);
        }
    }
}
