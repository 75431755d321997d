//! The map Transformer's positional index `P`: which learned position
//! embedding each map cell adds to its token.
//!
//! Two forms ([`MapPosition`]):
//! - **`rings`**, the paper's (§III-C) to the letter: a Gaussian kernel of
//!   scale `r/2` centred on the agent over the `2r × 2r` map, each distinct
//!   kernel value numbered by a consecutive integer, nearest first. The
//!   kernel is isotropic, so cells at one distance share an index: with a
//!   per-cell feed-forward and mean pooling, the encoder then sees the map
//!   only as a set of (content, ring) pairs and cannot tell left from right
//!   or ahead from behind (`crates/model/tests/direction.rs` shows it).
//! - **`cells`**: one index per cell, so a token knows where it is: the
//!   most general direction-aware form, as fine near the agent as the map
//!   itself, for `side²` rows of parameters (64 on the cpu preset). Rings
//!   crossed with angular sectors would keep the paper's kernel but add a
//!   sector count to choose, and on an 8 × 8 map still merge cells.
//!
//! The agent sits at the map's centre, between cells `r−1` and `r`, so the
//! offset of cell `i` from it is `i + ½ − r`. Kernel values are equal exactly
//! when squared distances are, so ring indices come from the integer
//! `(2i+1−2r)² + (2j+1−2r)²` and never from float comparisons.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// How map cells are numbered for the position embedding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MapPosition {
    /// The paper's Gaussian rings: one index per distance from the agent
    /// (blind to direction).
    Rings,
    /// One index per cell (sees direction). The default: docs/model.md,
    /// "Map position", has the measurements.
    #[default]
    Cells,
}

impl MapPosition {
    pub const ALL: [MapPosition; 2] = [MapPosition::Rings, MapPosition::Cells];

    /// The config name (`rings`, `cells`).
    pub fn name(self) -> &'static str {
        match self {
            MapPosition::Rings => "rings",
            MapPosition::Cells => "cells",
        }
    }

    /// `P` for a `side × side` map (row-major), and the number of distinct
    /// indices (rows of the position embedding).
    pub fn index(self, side: u32) -> (Vec<u32>, u32) {
        match self {
            MapPosition::Rings => position_index(side),
            MapPosition::Cells => ((0..side * side).collect(), side * side),
        }
    }
}

impl fmt::Display for MapPosition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for MapPosition {
    type Err = crate::config::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        MapPosition::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| crate::config::UnknownName {
                what: "map position",
                name: s.to_string(),
                expected: MapPosition::ALL.map(|p| p.name()).join(", "),
            })
    }
}

/// The paper's `P` for a `side × side` map (row-major): the Gaussian rings,
/// and the number of distinct indices.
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

    #[test]
    fn cells_number_every_cell_and_names_round_trip() {
        let (p, n) = MapPosition::Cells.index(8);
        assert_eq!(n, 64);
        assert_eq!(p, (0..64).collect::<Vec<u32>>());
        assert_eq!(MapPosition::Rings.index(8), position_index(8));
        for m in MapPosition::ALL {
            assert_eq!(m.name().parse::<MapPosition>().unwrap(), m);
        }
        assert!("ring"
            .parse::<MapPosition>()
            .unwrap_err()
            .to_string()
            .contains("cells"));
    }
}
