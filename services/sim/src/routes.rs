//! Which mapper and which policy replica serves each of this sim's envs
//! (docs/protocol.md, "Replicas"). The sim is the one authority for its
//! envs, so the split needs no agreement between replicas: each
//! observation names, in its [`mast_msgs::Route`] attachment, the one
//! mapper that maps it and the one policy that answers it.
//!
//! The rules, per service:
//! - only live replicas get envs; replicas on the sim's own host first
//!   (images then stay off the links), any host when none is local;
//! - an env whose replica went gets another one at once (the sim publishes
//!   its observation again with the new route);
//! - an env without one gets the first that appears;
//! - at an episode's start an env moves to the best replica, the least
//!   loaded, ties broken by rank (below): a replica that joins takes its
//!   share as episodes end, and no episode changes hands mid-way while its
//!   replica lives (the policy's recurrent state and the mapper's map stay
//!   where they are).
//!
//! Ties go to the replica that ranks first for this sim: a hash of the
//! sim's id and the replica's (rendezvous hashing). Each sim balances only
//! its own envs, so with ties to the smaller id every sim would pick the
//! same replicas (3 sims of 2 envs would leave a third policy idle); by
//! rank, sims spread over all of them. The split is a function of the
//! replicas alive and the order episodes end in.

use mast_bus::ReplicaId;
use std::collections::BTreeMap;

/// One service's replicas and the envs given to each.
#[derive(Debug)]
pub struct Pool {
    /// Live replicas and their hosts.
    members: BTreeMap<ReplicaId, String>,
    /// Each env's replica; `None` while no replica lives.
    of: BTreeMap<u32, Option<ReplicaId>>,
    /// The sim's own id: the ties' rank depends on it.
    owner: ReplicaId,
}

/// FNV-1a of `owner/replica`: the rank of `replica` for ties in `owner`'s
/// pool (stable across processes and builds).
fn rank(owner: &ReplicaId, replica: &ReplicaId) -> u64 {
    let bytes = owner
        .0
        .bytes()
        .chain(std::iter::once(b'/'))
        .chain(replica.0.bytes());
    bytes.fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

impl Pool {
    /// A pool for `envs` of the sim `owner`, none of them served yet.
    pub fn new(envs: impl Iterator<Item = u32>, owner: &ReplicaId) -> Pool {
        Pool {
            members: BTreeMap::new(),
            of: envs.map(|e| (e, None)).collect(),
            owner: owner.clone(),
        }
    }

    /// The replica serving `env`.
    pub fn of(&self, env: u32) -> Option<&ReplicaId> {
        self.of.get(&env).and_then(Option::as_ref)
    }

    /// Live replicas.
    pub fn len(&self) -> usize {
        self.members.len()
    }

    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// Envs given to `r`, leaving `env` out.
    fn load(&self, r: &ReplicaId, env: u32) -> usize {
        self.of
            .iter()
            .filter(|(&e, o)| e != env && o.as_ref() == Some(r))
            .count()
    }

    /// Whether `r` may serve envs of a sim on `host`: it is local, or
    /// nothing is.
    fn eligible(&self, r: &ReplicaId, host: &str) -> bool {
        let any_local = self.members.values().any(|h| h == host);
        self.members.get(r).is_some_and(|h| !any_local || h == host)
    }

    /// The best replica for `env` of a sim on `host`: eligible, least
    /// loaded (not counting `env`), first by [`rank`].
    fn best(&self, env: u32, host: &str) -> Option<ReplicaId> {
        self.members
            .keys()
            .filter(|r| self.eligible(r, host))
            .min_by_key(|r| (self.load(r, env), rank(&self.owner, r), (*r).clone()))
            .cloned()
    }

    /// Replica `r` on `r_host` lives: it takes every env that has none.
    /// Returns the envs whose replica changed.
    pub fn join(&mut self, r: ReplicaId, r_host: String, host: &str) -> Vec<u32> {
        self.members.insert(r, r_host);
        let orphans: Vec<u32> = self
            .of
            .iter()
            .filter(|(_, o)| o.is_none())
            .map(|(&e, _)| e)
            .collect();
        for &e in &orphans {
            let best = self.best(e, host);
            self.of.insert(e, best);
        }
        orphans
    }

    /// Replica `r` went: its envs go to the others. Returns them.
    pub fn leave(&mut self, r: &ReplicaId, host: &str) -> Vec<u32> {
        if self.members.remove(r).is_none() {
            return Vec::new();
        }
        let moved: Vec<u32> = self
            .of
            .iter()
            .filter(|(_, o)| o.as_ref() == Some(r))
            .map(|(&e, _)| e)
            .collect();
        for &e in &moved {
            self.of.insert(e, None);
            let best = self.best(e, host);
            self.of.insert(e, best);
        }
        moved
    }

    /// At `env`'s episode start: moves it to the best replica (least
    /// loaded, then first by rank) unless it is there. Each move lowers
    /// the pool's (load, rank) order, so envs settle and do not swap back
    /// and forth. Returns whether the replica changed.
    pub fn rebalance(&mut self, env: u32, host: &str) -> bool {
        let Some(best) = self.best(env, host) else {
            return false;
        };
        if self.of(env) == Some(&best) {
            return false;
        }
        self.of.insert(env, Some(best));
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(s: &str) -> ReplicaId {
        ReplicaId(s.into())
    }

    fn loads(p: &Pool) -> BTreeMap<String, usize> {
        let mut m = BTreeMap::new();
        for o in p.of.values().flatten() {
            *m.entry(o.0.clone()).or_default() += 1;
        }
        m
    }

    #[test]
    fn a_joining_replica_takes_its_share_at_episode_starts_and_a_dead_ones_envs_move_at_once() {
        let mut p = Pool::new(0..4, &id("sim"));
        assert_eq!(p.join(id("a"), "h".into(), "h"), vec![0, 1, 2, 3]);
        assert!((0..4).all(|e| p.of(e) == Some(&id("a"))));
        // b joins: nothing moves until episodes start.
        assert!(p.join(id("b"), "h".into(), "h").is_empty());
        assert!(p.rebalance(0, "h"));
        assert!(p.rebalance(1, "h"));
        assert!(!p.rebalance(2, "h"), "2 and 2: stays");
        assert!(!p.rebalance(3, "h"));
        assert_eq!(
            loads(&p),
            BTreeMap::from([("a".into(), 2), ("b".into(), 2)])
        );
        // b dies: its two envs go to a at once.
        let mut moved = p.leave(&id("b"), "h");
        moved.sort();
        assert_eq!(moved, vec![0, 1]);
        assert_eq!(loads(&p), BTreeMap::from([("a".into(), 4)]));
        // The last one dies: nobody serves.
        p.leave(&id("a"), "h");
        assert!((0..4).all(|e| p.of(e).is_none()));
        assert!(p.is_empty());
    }

    #[test]
    fn local_replicas_come_first_and_remote_ones_fill_in() {
        let mut p = Pool::new(0..2, &id("sim"));
        p.join(id("remote"), "far".into(), "near");
        assert_eq!(p.of(0), Some(&id("remote")));
        p.join(id("z-local"), "near".into(), "near");
        // At the next episode start the env comes home.
        assert!(p.rebalance(0, "near"));
        assert!(p.rebalance(1, "near"));
        assert_eq!(p.of(0), Some(&id("z-local")));
        assert_eq!(p.of(1), Some(&id("z-local")));
        // The local one dies: the remote one takes over at once.
        assert_eq!(p.leave(&id("z-local"), "near").len(), 2);
        assert_eq!(p.of(1), Some(&id("remote")));
        // A replica that was never seen leaving changes nothing.
        assert!(p.leave(&id("ghost"), "near").is_empty());
    }

    #[test]
    fn sims_break_ties_differently_so_every_replica_gets_envs() {
        // Three policies, sims of 2 envs each: a sim uses two of them.
        let replicas = ["p1", "p2", "p3"].map(id);
        let mut used = BTreeMap::<String, usize>::new();
        let mut pairs = std::collections::BTreeSet::new();
        for sim in [
            "3f9a0c41d2e877b5",
            "06c2ffee10b39a44",
            "a1b2c3d4e5f60718",
            "77d0e1f2a3b4c5d6",
        ] {
            let mut p = Pool::new(0..2, &id(sim));
            for r in &replicas {
                p.join(r.clone(), "h".into(), "h");
            }
            // The first episodes start: the envs settle, and stay.
            for _ in 0..2 {
                p.rebalance(0, "h");
                p.rebalance(1, "h");
            }
            assert!(!p.rebalance(0, "h") && !p.rebalance(1, "h"), "settled");
            let mut chosen: Vec<String> = loads(&p).into_keys().collect();
            assert_eq!(chosen.len(), 2, "a sim's two envs go to two replicas");
            for c in &chosen {
                *used.entry(c.clone()).or_default() += 1;
            }
            chosen.sort();
            pairs.insert(chosen);
            // The same sim ends the same way whatever order they joined in.
            let mut again = Pool::new(0..2, &id(sim));
            for r in replicas.iter().rev() {
                again.join(r.clone(), "h".into(), "h");
            }
            for _ in 0..2 {
                again.rebalance(0, "h");
                again.rebalance(1, "h");
            }
            assert_eq!(loads(&again), loads(&p));
        }
        assert_eq!(used.len(), 3, "every replica serves some sim: {used:?}");
        assert!(
            pairs.len() > 1,
            "sims do not all pick the same pair: {pairs:?}"
        );
    }
}
