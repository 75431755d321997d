//! The map Transformer's positional index `P` (paper §III-C): a Gaussian
//! kernel of scale `r/2` centred on the agent over the `2r × 2r` map, each
//! distinct kernel value numbered by a consecutive integer, nearest first.
//!
//! The agent sits at the map's centre, between cells `r−1` and `r`, so the
//! offset of cell `i` from it is `i + ½ − r`. Kernel values are equal exactly
//! when squared distances are, so indices come from the integer
//! `(2i+1−2r)² + (2j+1−2r)²` and never from float comparisons: cells at the
//! same distance share an index, and the index is symmetric under flips and
//! transposition.

/// `P` for a `side × side` map (row-major), and the number of distinct
/// indices.
pub fn position_index(side: u32) -> (Vec<u32>, u32) {
    let s = side as i64;
    let d2 = |i: i64, j: i64| (2 * i + 1 - s).pow(2) + (2 * j + 1 - s).pow(2);
    let mut distinct: Vec<i64> = (0..s).flat_map(|i| (0..s).map(move |j| d2(i, j))).collect();
    distinct.sort_unstable();
    distinct.dedup();
    let index = (0..s)
        .flat_map(|i| (0..s).map(move |j| (i, j)))
        .map(|(i, j)| distinct.binary_search(&d2(i, j)).expect("listed above") as u32)
        .collect();
    (index, distinct.len() as u32)
}

/// The Gaussian kernel itself, `exp(−d² / (2σ²))` with `σ = r/2` and `d` in
/// cells, row-major (for plots and the telemetry overlay).
pub fn gaussian_kernel(side: u32) -> Vec<f32> {
    let r = side as f32 / 2.0;
    let sigma = r / 2.0;
    (0..side)
        .flat_map(|i| (0..side).map(move |j| (i, j)))
        .map(|(i, j)| {
            let (di, dj) = (i as f32 + 0.5 - r, j as f32 + 0.5 - r);
            (-(di * di + dj * dj) / (2.0 * sigma * sigma)).exp()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_number_the_distinct_kernel_values_nearest_first() {
        for side in [2u32, 4, 8, 16, 32] {
            let (p, n) = position_index(side);
            let k = gaussian_kernel(side);
            let s = side as usize;
            // One index per distinct kernel value, ordered by decreasing value.
            let mut values: Vec<f32> = k.clone();
            values.sort_by(|a, b| b.total_cmp(a));
            values.dedup_by(|a, b| (*a - *b).abs() < 1e-7);
            assert_eq!(values.len() as u32, n, "side {side}");
            for c in 0..s * s {
                let expected = values.iter().position(|v| (v - k[c]).abs() < 1e-7).unwrap();
                assert_eq!(p[c] as usize, expected);
            }
            // The four cells around the agent are index 0; the corners the last.
            let centre = [
                (s / 2 - 1) * s + s / 2 - 1,
                (s / 2 - 1) * s + s / 2,
                (s / 2) * s + s / 2 - 1,
                (s / 2) * s + s / 2,
            ];
            assert!(centre.iter().all(|&c| p[c] == 0));
            assert_eq!(p[0], n - 1);
            // Symmetric under vertical and horizontal flips and transposition.
            for i in 0..s {
                for j in 0..s {
                    let v = p[i * s + j];
                    assert_eq!(v, p[(s - 1 - i) * s + j]);
                    assert_eq!(v, p[i * s + (s - 1 - j)]);
                    assert_eq!(v, p[j * s + i]);
                }
            }
        }
        // 16×16: 36 pairs a ≤ b of the odd offsets 1..15, of which 4 repeat a
        // sum of squares (e.g. 1²+7² = 5²+5²): 32 indices.
        assert_eq!(position_index(4).1, 3);
        assert_eq!(position_index(16).1, 32);
        assert_eq!(position_index(32).1, 109);
    }
}
