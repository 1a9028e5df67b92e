//! A process-wide cache of offline tables (`static`, `opt`), one per problem,
//! shared by every controller instance and thread.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use crate::problem::{Plant, Problem};

/// A problem as a hash key (floats by their bits): the plant, the noise's
/// covariance, every entry of the cost, the horizon.
#[derive(Clone, PartialEq, Eq, Hash)]
struct ProblemKey {
    plant: Plant,
    noise: Vec<u64>,
    cost: Vec<u64>,
    horizon: usize,
    bounds: Vec<u64>,
    constraints: Vec<u64>,
    /// What else the table depends on (its size), 0 where nothing.
    extra: u64,
}

impl From<&Problem> for ProblemKey {
    fn from(p: &Problem) -> Self {
        let c = &p.cost;
        ProblemKey {
            plant: p.plant.clone(),
            noise: p
                .noise
                .std()
                .iter()
                .chain(p.noise.cov())
                .map(|v| v.to_bits())
                .collect(),
            cost: c
                .q()
                .iter()
                .chain(c.r())
                .chain(c.p())
                .chain(c.x_ref())
                .chain(c.u_ref())
                .map(|v| v.to_bits())
                .collect(),
            horizon: p.horizon,
            bounds: p
                .bounds
                .lo()
                .iter()
                .chain(p.bounds.hi())
                .map(|v| v.to_bits())
                .collect(),
            constraints: p.constraints.key_bits(),
            extra: 0,
        }
    }
}

/// Tables of type `T` by problem, built on first use.
pub(crate) struct TableCache<T> {
    map: OnceLock<Mutex<HashMap<ProblemKey, Arc<T>>>>,
}

impl<T> TableCache<T> {
    /// An empty cache (usable in a `static`).
    pub(crate) const fn new() -> Self {
        TableCache {
            map: OnceLock::new(),
        }
    }

    /// The table for `problem`, from the cache or from `build`.
    pub(crate) fn get_or_build(&self, problem: &Problem, build: impl FnOnce() -> T) -> Arc<T> {
        self.get_or_build_keyed(problem, 0, build)
    }

    /// [`TableCache::get_or_build`] for a table that also depends on `extra`.
    pub(crate) fn get_or_build_keyed(
        &self,
        problem: &Problem,
        extra: u64,
        build: impl FnOnce() -> T,
    ) -> Arc<T> {
        let mut key = ProblemKey::from(problem);
        key.extra = extra;
        let map = self.map.get_or_init(|| Mutex::new(HashMap::new()));
        if let Some(t) = map.lock().unwrap_or_else(|e| e.into_inner()).get(&key) {
            return Arc::clone(t);
        }
        // Built outside the lock so other problems are not held up; a race
        // only builds the same table twice.
        let table = Arc::new(build());
        let mut guard = map.lock().unwrap_or_else(|e| e.into_inner());
        Arc::clone(guard.entry(key).or_insert(table))
    }
}
