//! Dataset splits: which generator seed builds house `k` of a split.
//!
//! Seeds are `k * 3 + split_index` mixed through SplitMix64, so the seed sets
//! of train, val and test are disjoint by construction: no seed, hence no
//! house, belongs to two splits.

use mast_msgs::seed::splitmix64;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A dataset split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    /// All splits, in order.
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    fn index(self) -> u64 {
        match self {
            Split::Train => 0,
            Split::Val => 1,
            Split::Test => 2,
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }

    /// The generator seed of house `house` of this split.
    pub fn house_seed(self, house: u32) -> u64 {
        splitmix64(house as u64 * 3 + self.index())
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Error for an unknown split name.
#[derive(Debug, thiserror::Error)]
#[error("unknown split `{0}` (expected train, val or test)")]
pub struct UnknownSplit(pub String);

impl FromStr for Split {
    type Err = UnknownSplit;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "train" => Ok(Split::Train),
            "val" => Ok(Split::Val),
            "test" => Ok(Split::Test),
            other => Err(UnknownSplit(other.to_string())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn seeds_are_disjoint_across_splits() {
        let mut seen = HashSet::new();
        for split in Split::ALL {
            for k in 0..10_000 {
                assert!(
                    seen.insert(split.house_seed(k)),
                    "{split} house {k} repeats a seed"
                );
            }
        }
    }

    #[test]
    fn parse_names() {
        for s in Split::ALL {
            assert_eq!(s.name().parse::<Split>().unwrap(), s);
        }
        assert!("validation".parse::<Split>().is_err());
    }
}
