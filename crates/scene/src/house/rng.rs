//! The generator's random numbers: one `Pcg64Mcg` stream and the few ways
//! it is drawn from (a uniform float, a coin with a given chance, a
//! Fisher–Yates shuffle). Every draw of a house goes through these, in a
//! fixed order, so that a seed always gives the same house.

use rand::RngExt;
use rand_pcg::Pcg64Mcg;

/// The generator's random number stream.
pub(super) type Rng = Pcg64Mcg;

pub(super) fn uni(rng: &mut Rng, a: f32, b: f32) -> f32 {
    if b > a {
        rng.random_range(a..b)
    } else {
        a
    }
}

pub(super) fn chance(rng: &mut Rng, p: f32) -> bool {
    rng.random::<f32>() < p
}

pub(super) fn shuffle<T>(rng: &mut Rng, v: &mut [T]) {
    for i in (1..v.len()).rev() {
        let j = rng.random_range(0..=i);
        v.swap(i, j);
    }
}
