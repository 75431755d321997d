//! The mutations: byte-level ones for any input, and structure-aware ones
//! that decode a seed into a CBOR, JSON or TOML tree, change one node and
//! encode it again.

use mast_msgs::seed::splitmix64;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// The random source of one input: a function of (run seed, input index).
pub fn rng_for(seed: u64, index: u64) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(splitmix64(seed ^ splitmix64(index)))
}

/// Bytes that mean something to CBOR (major-type heads with 8-byte
/// arguments, indefinite lengths, break, float heads) or are boundaries.
const INTERESTING_BYTES: [u8; 16] = [
    0x00, 0x01, 0x7f, 0x80, 0xff, 0x1b, 0x3b, 0x5b, 0x5f, 0x7b, 0x7f, 0x9b, 0x9f, 0xbb, 0xbf, 0xfb,
];

const INTERESTING_U64: [u64; 10] = [
    0,
    1,
    0x7f,
    0xff,
    0xffff,
    0x7fff_ffff,
    0xffff_ffff,
    0x1_0000_0000,
    i64::MAX as u64,
    u64::MAX,
];

/// One byte-level mutation of `data` in place (`other`: a seed to splice from).
pub fn bytes(rng: &mut Pcg64Mcg, data: &mut Vec<u8>, other: &[u8]) {
    let len = data.len();
    let at = |rng: &mut Pcg64Mcg, n: usize| if n == 0 { 0 } else { rng.random_range(0..n) };
    match rng.random_range(0..9u32) {
        0 if len > 0 => {
            let i = at(rng, len);
            data[i] ^= 1 << rng.random_range(0..8u32);
        }
        1 if len > 0 => {
            let i = at(rng, len);
            data[i] = INTERESTING_BYTES[rng.random_range(0..INTERESTING_BYTES.len())];
        }
        2 => {
            let i = at(rng, len + 1);
            let n = rng.random_range(1..=16usize);
            let ins: Vec<u8> = (0..n).map(|_| rng.random::<u8>()).collect();
            data.splice(i..i, ins);
        }
        3 if len > 1 => {
            let i = at(rng, len);
            let n = rng.random_range(1..=(len - i).min(64));
            data.drain(i..i + n);
        }
        4 if len > 1 => {
            let i = at(rng, len);
            let n = rng.random_range(1..=(len - i).min(64));
            let copy = data[i..i + n].to_vec();
            let j = at(rng, len + 1);
            data.splice(j..j, copy);
        }
        5 if len > 0 => {
            let n = at(rng, len);
            data.truncate(n);
        }
        6 if len >= 8 => {
            let width = [2usize, 4, 8][rng.random_range(0..3)];
            let i = at(rng, len - width + 1);
            let v = INTERESTING_U64[rng.random_range(0..INTERESTING_U64.len())];
            let b = if rng.random_bool(0.5) {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            };
            data[i..i + width].copy_from_slice(&b[8 - width..]);
        }
        7 if !other.is_empty() => {
            let i = at(rng, len + 1);
            let j = at(rng, other.len());
            data.truncate(i);
            data.extend_from_slice(&other[j..]);
        }
        _ if len > 0 => {
            let i = at(rng, len);
            data[i] = rng.random();
        }
        _ => data.push(rng.random()),
    }
}

/// One change to a random node of a CBOR tree.
pub fn cbor(rng: &mut Pcg64Mcg, v: &mut ciborium::Value) {
    use ciborium::Value as V;
    let nodes = count_cbor(v);
    let mut target = rng.random_range(0..nodes.max(1));
    let Some(node) = nth_cbor(v, &mut target) else {
        return;
    };
    *node = match std::mem::replace(node, V::Null) {
        V::Integer(i) => match rng.random_range(0..5u32) {
            0 => V::Integer(0.into()),
            1 => V::Integer(u64::MAX.into()),
            2 => V::Integer((-1i64).into()),
            3 => V::Float(f64::NAN),
            _ => {
                let n: i128 = i.into();
                V::Integer(((n as i64).wrapping_add(rng.random_range(-3..=3i64))).into())
            }
        },
        V::Float(_) => V::Float(
            [
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                -0.0,
                1e38,
                3.5e38,
                -1e-45,
            ][rng.random_range(0..7)],
        ),
        V::Text(t) => match rng.random_range(0..4u32) {
            0 => V::Text(String::new()),
            1 => V::Text(t.repeat(rng.random_range(2..50))),
            2 => V::Text("é\u{0}\u{202e}*/$#".into()),
            _ => V::Bytes(t.into_bytes()),
        },
        V::Bytes(mut b) => match rng.random_range(0..4u32) {
            0 => V::Bytes(Vec::new()),
            1 => {
                let keep = if b.is_empty() {
                    0
                } else {
                    rng.random_range(0..b.len())
                };
                b.truncate(keep);
                V::Bytes(b)
            }
            2 => {
                let n = rng.random_range(1..4096usize);
                b.extend((0..n).map(|_| rng.random::<u8>()));
                V::Bytes(b)
            }
            _ => V::Text(String::from_utf8_lossy(&b).into_owned()),
        },
        V::Array(mut a) => match rng.random_range(0..4u32) {
            0 => V::Array(Vec::new()),
            1 if !a.is_empty() => {
                let i = rng.random_range(0..a.len());
                a.remove(i);
                V::Array(a)
            }
            2 if !a.is_empty() => {
                let i = rng.random_range(0..a.len());
                let dup = a[i].clone();
                a.insert(i, dup);
                V::Array(a)
            }
            _ => V::Map(vec![]),
        },
        V::Map(mut m) => match rng.random_range(0..4u32) {
            0 if !m.is_empty() => {
                let i = rng.random_range(0..m.len());
                m.remove(i);
                V::Map(m)
            }
            1 if !m.is_empty() => {
                let i = rng.random_range(0..m.len());
                let dup = m[i].clone();
                m.push(dup);
                V::Map(m)
            }
            2 => {
                m.push((V::Text("unknown_field".into()), V::Integer(1.into())));
                V::Map(m)
            }
            _ => V::Array(vec![]),
        },
        V::Bool(b) => V::Bool(!b),
        V::Null => V::Integer(0.into()),
        other => other,
    };
}

fn count_cbor(v: &ciborium::Value) -> usize {
    use ciborium::Value as V;
    1 + match v {
        V::Array(a) => a.iter().map(count_cbor).sum(),
        V::Map(m) => m.iter().map(|(_, v)| count_cbor(v)).sum(),
        V::Tag(_, b) => count_cbor(b),
        _ => 0,
    }
}

fn nth_cbor<'a>(v: &'a mut ciborium::Value, n: &mut usize) -> Option<&'a mut ciborium::Value> {
    use ciborium::Value as V;
    if *n == 0 {
        return Some(v);
    }
    *n -= 1;
    match v {
        V::Array(a) => a.iter_mut().find_map(|c| nth_cbor(c, n)),
        V::Map(m) => m.iter_mut().find_map(|(_, c)| nth_cbor(c, n)),
        V::Tag(_, b) => nth_cbor(b, n),
        _ => None,
    }
}

/// One change to a random node of a JSON tree (glTF documents).
pub fn json(rng: &mut Pcg64Mcg, v: &mut serde_json::Value) {
    use serde_json::Value as J;
    let nodes = count_json(v);
    let mut target = rng.random_range(0..nodes.max(1));
    let Some(node) = nth_json(v, &mut target) else {
        return;
    };
    *node = match std::mem::replace(node, J::Null) {
        J::Number(_) => match rng.random_range(0..6u32) {
            0 => J::from(-1),
            1 => J::from(u64::MAX),
            2 => J::from(4_294_967_295u64),
            3 => J::from(1e308),
            4 => J::from(0),
            _ => J::from(rng.random_range(0..64u32)),
        },
        J::String(s) => match rng.random_range(0..4u32) {
            0 => J::String(String::new()),
            1 => J::String("data:application/octet-stream;base64,!!!".into()),
            2 => J::String("../../../../etc/passwd".into()),
            _ => J::String(s.repeat(3)),
        },
        J::Array(mut a) => match rng.random_range(0..3u32) {
            0 => J::Array(Vec::new()),
            1 if !a.is_empty() => {
                let i = rng.random_range(0..a.len());
                let dup = a[i].clone();
                a.push(dup);
                J::Array(a)
            }
            _ => J::Object(Default::default()),
        },
        J::Object(mut o) => {
            if !o.is_empty() && rng.random_bool(0.7) {
                let i = rng.random_range(0..o.len());
                let k = o.keys().nth(i).cloned().unwrap();
                o.remove(&k);
            } else {
                o.insert("extras".into(), J::from(1));
            }
            J::Object(o)
        }
        J::Bool(b) => J::Bool(!b),
        J::Null => J::from(0),
    };
}

fn count_json(v: &serde_json::Value) -> usize {
    1 + match v {
        serde_json::Value::Array(a) => a.iter().map(count_json).sum(),
        serde_json::Value::Object(o) => o.values().map(count_json).sum(),
        _ => 0,
    }
}

fn nth_json<'a>(v: &'a mut serde_json::Value, n: &mut usize) -> Option<&'a mut serde_json::Value> {
    if *n == 0 {
        return Some(v);
    }
    *n -= 1;
    match v {
        serde_json::Value::Array(a) => a.iter_mut().find_map(|c| nth_json(c, n)),
        serde_json::Value::Object(o) => o.values_mut().find_map(|c| nth_json(c, n)),
        _ => None,
    }
}

/// Values a TOML setting or an environment value may be given instead of
/// the right one.
pub const ODD_VALUES: [&str; 16] = [
    "nan",
    "inf",
    "-inf",
    "-1",
    "0",
    "18446744073709551616",
    "1e400",
    "\"\"",
    "\"x\"",
    "[]",
    "[[[[[[[[[[]]]]]]]]]]",
    "{}",
    "true",
    "'unterminated",
    "\"\\u0000\"",
    "1979-05-27T07:32:00Z",
];

/// One line-level change to a text (TOML, OBJ): a value swapped for an
/// odd one, a line deleted or duplicated, or a number made extreme.
pub fn lines(rng: &mut Pcg64Mcg, text: &mut String) {
    let mut ls: Vec<String> = text.lines().map(str::to_string).collect();
    if ls.is_empty() {
        ls.push(String::new());
    }
    let i = rng.random_range(0..ls.len());
    match rng.random_range(0..5u32) {
        0 => {
            let odd = ODD_VALUES[rng.random_range(0..ODD_VALUES.len())];
            if let Some((k, _)) = ls[i].split_once('=') {
                ls[i] = format!("{k}= {odd}");
            } else {
                // OBJ-style: replace one whitespace-separated field.
                let mut f: Vec<String> = ls[i].split_whitespace().map(str::to_string).collect();
                if f.len() > 1 {
                    let j = rng.random_range(1..f.len());
                    f[j] = odd.to_string();
                }
                ls[i] = f.join(" ");
            }
        }
        1 => {
            ls.remove(i);
        }
        2 => {
            let dup = ls[i].clone();
            ls.insert(i, dup);
        }
        3 => {
            let n = [
                "0",
                "-1",
                "99999999",
                "-99999999",
                "1e39",
                "nan",
                "4294967296",
            ][rng.random_range(0..7)];
            let mut f: Vec<String> = ls[i].split_whitespace().map(str::to_string).collect();
            if f.len() > 1 {
                let j = rng.random_range(1..f.len());
                f[j] = n.to_string();
                ls[i] = f.join(" ");
            }
        }
        _ => {
            let header = [
                "[sim]",
                "[sim.task]",
                "[bus]",
                "[[sim]]",
                "[sim.camera]",
                "o x",
                "g",
            ][rng.random_range(0..7)];
            ls.insert(i, header.to_string());
        }
    }
    *text = ls.join("\n");
}
