//! The order of scan ids, one comparator for every table and pairing rule: natural order, so that
//! unpadded ids sort as people count (`2` before `10`), and padded ones (`0002`, `0010`) as before.
use std::cmp::Ordering;
use std::collections::BTreeMap;

/// Natural order: an id is a sequence of runs, digit runs and text runs; runs compare one by one,
/// digit runs by their value (any length, no overflow), text runs by their bytes, a digit run
/// before a text run, a shorter sequence first. Ids whose runs are equal (`2`, `02`) then compare
/// as plain strings, so the order is total (sorting never sees an inconsistent comparator) and
/// agrees with string equality.
pub fn cmp(a: &str, b: &str) -> Ordering {
    let (mut x, mut y) = (a.as_bytes(), b.as_bytes());
    loop {
        let (tx, rx) = token(x);
        let (ty, ry) = token(y);
        let o = match (tx, ty) {
            (None, None) => return a.cmp(b),
            (None, Some(_)) => Ordering::Less,
            (Some(_), None) => Ordering::Greater,
            (Some(Token::Digits(p)), Some(Token::Digits(q))) => {
                let (p, q) = (trim_zeros(p), trim_zeros(q));
                p.len().cmp(&q.len()).then_with(|| p.cmp(q))
            }
            (Some(Token::Digits(_)), Some(Token::Text(_))) => Ordering::Less,
            (Some(Token::Text(_)), Some(Token::Digits(_))) => Ordering::Greater,
            (Some(Token::Text(p)), Some(Token::Text(q))) => p.cmp(q),
        };
        if o != Ordering::Equal {
            return o;
        }
        x = rx;
        y = ry;
    }
}

enum Token<'a> {
    Digits(&'a [u8]),
    Text(&'a [u8]),
}

/// The first run of `s` and the rest.
fn token(s: &[u8]) -> (Option<Token<'_>>, &[u8]) {
    let Some(first) = s.first() else {
        return (None, s);
    };
    let digit = first.is_ascii_digit();
    let n = s.iter().take_while(|c| c.is_ascii_digit() == digit).count();
    let (run, rest) = s.split_at(n);
    let t = if digit {
        Token::Digits(run)
    } else {
        Token::Text(run)
    };
    (Some(t), rest)
}

fn trim_zeros(s: &[u8]) -> &[u8] {
    let n = s.iter().take_while(|&&c| c == b'0').count();
    &s[n..]
}

/// Sorts scan ids in natural order.
pub fn sort(ids: &mut [String]) {
    ids.sort_by(|a, b| cmp(a, b));
}

/// The entries of a map keyed by scan id, in natural order.
pub fn sorted<V>(map: BTreeMap<String, V>) -> Vec<(String, V)> {
    let mut v: Vec<(String, V)> = map.into_iter().collect();
    v.sort_by(|a, b| cmp(&a.0, &b.0));
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sorted_ids(ids: &[&str]) -> Vec<String> {
        let mut v: Vec<String> = ids.iter().map(|s| s.to_string()).collect();
        sort(&mut v);
        v
    }

    #[test]
    fn unpadded_ids_sort_as_numbers_and_padded_ones_as_before() {
        assert_eq!(
            sorted_ids(&["10", "2", "1", "100", "9"]),
            ["1", "2", "9", "10", "100"]
        );
        assert_eq!(
            sorted_ids(&["0010", "0002", "0001"]),
            ["0001", "0002", "0010"]
        );
        assert_eq!(
            sorted_ids(&["pose10", "pose2", "pose1b", "pose1a", "a"]),
            ["a", "pose1a", "pose1b", "pose2", "pose10"]
        );
        // leading zeros: equal value, then string order (total, consistent with ==)
        assert_eq!(sorted_ids(&["2", "02", "002"]), ["002", "02", "2"]);
        assert_eq!(cmp("2", "2"), Ordering::Equal);
        assert_ne!(cmp("02", "2"), Ordering::Equal);
        // digit runs longer than any integer type
        assert_eq!(
            cmp("99999999999999999999999", "100000000000000000000000"),
            Ordering::Less
        );
        // non-ASCII text compares without panicking on a char boundary
        assert_eq!(sorted_ids(&["é2", "é10", "e"]), ["e", "é2", "é10"]);
    }

    #[test]
    fn the_order_is_total_on_awkward_ids() {
        let ids = [
            "", "0", "00", "1", "01", "a", "a1", "a01", "a1b", "ab", "1a", "a-1", "a.2", "10",
            "9x", "x9", "é", "é1", "1é", "-",
        ];
        for a in ids {
            assert_eq!(cmp(a, a), Ordering::Equal);
            for b in ids {
                assert_eq!(cmp(a, b), cmp(b, a).reverse(), "{a:?} {b:?}");
                assert_eq!(cmp(a, b) == Ordering::Equal, a == b, "{a:?} {b:?}");
                for c in ids {
                    if cmp(a, b) == Ordering::Less && cmp(b, c) == Ordering::Less {
                        assert_eq!(cmp(a, c), Ordering::Less, "{a:?} {b:?} {c:?}");
                    }
                }
            }
        }
    }
}
