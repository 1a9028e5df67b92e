//! Where today's methods start their Newton iteration (`--starts`): init's
//! plan, the LQ plan of init's continuation, the target control everywhere,
//! and (`tree`) each scenario's own noise-free plan. A call runs Newton from
//! each start of the set and keeps the lowest objective reached at a strict
//! local minimum (docs/ALGORITHMS.md#starts).

use serde::{Serialize, Serializer};

use super::nd::stages::PlantStages;
use super::nd::tree::{Shape, TreeNewton};
use super::newton::{minimise, LineSearch, NewtonStats, MAX_NEWTON};
use crate::error::{Error, Result};
use crate::problem::Problem;

/// One start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Start {
    /// init's plan (every node of a stage its control).
    Init,
    /// The LQ plan: the solution of init's continuation at gamma = 0.
    Lq,
    /// The target control `u_ref` everywhere (do-mpc's default start is zero).
    Reference,
    /// `tree`: every scenario's own noise-free plan (the deterministic
    /// problem along its noise values, solved from init's plan), each node
    /// the probability-weighted mean over the scenarios through it. The
    /// open-loop methods ignore it.
    Scenarios,
}

impl Start {
    /// Every start, in the order a call tries them.
    pub const ALL: [Start; 4] = [Start::Init, Start::Lq, Start::Reference, Start::Scenarios];

    pub fn name(self) -> &'static str {
        match self {
            Start::Init => "init",
            Start::Lq => "lq",
            Start::Reference => "ref",
            Start::Scenarios => "scenarios",
        }
    }

    fn bit(self) -> u8 {
        1 << Start::ALL.iter().position(|&s| s == self).unwrap_or(0)
    }
}

/// A set of starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Starts(u8);

impl Default for Starts {
    /// init's plan only.
    fn default() -> Self {
        Starts::INIT
    }
}

impl Starts {
    /// init's plan only (the default).
    pub const INIT: Starts = Starts(1);

    /// The starts of the set, in the order a call tries them.
    pub fn list(self) -> Vec<Start> {
        Start::ALL
            .into_iter()
            .filter(|s| self.0 & s.bit() != 0)
            .collect()
    }

    pub fn contains(self, s: Start) -> bool {
        self.0 & s.bit() != 0
    }

    /// `init,lq`, as the command line takes it.
    pub fn label(self) -> String {
        self.list()
            .iter()
            .map(|s| s.name())
            .collect::<Vec<_>>()
            .join(",")
    }
}

impl std::str::FromStr for Starts {
    type Err = Error;
    fn from_str(text: &str) -> Result<Starts> {
        let mut bits = 0u8;
        for name in text.split(',').map(str::trim) {
            let start = Start::ALL
                .into_iter()
                .find(|s| s.name() == name)
                .ok_or_else(|| {
                    Error::invalid(
                        "starts",
                        format!(
                            "'{name}' in '{text}' (expected a comma-separated list of: {})",
                            Start::ALL.map(|s| s.name()).join(", ")
                        ),
                    )
                })?;
            bits |= start.bit();
        }
        Ok(Starts(bits))
    }
}

impl Serialize for Starts {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(&self.label())
    }
}

/// Each scenario's noise-free plan on a tree, combined into node controls.
#[derive(Clone, Debug)]
pub struct ScenarioPlans {
    chain: TreeNewton<PlantStages>,
    /// The parent of every node (the root its own).
    parent: Vec<usize>,
    acc: Vec<f64>,
    weight: Vec<f64>,
    path: Vec<usize>,
    pub stats: NewtonStats,
}

impl ScenarioPlans {
    /// The workspace for `problem` on the tree `shape` (nz = n states).
    pub fn new(problem: &Problem, shape: &Shape) -> ScenarioPlans {
        let n = problem.states();
        let mut parent = vec![0; shape.nodes()];
        for node in 0..shape.controls {
            let first = shape.child_first[node];
            for p in &mut parent[first..first + shape.child_count[node]] {
                *p = node;
            }
        }
        ScenarioPlans {
            chain: TreeNewton::new(
                PlantStages {
                    problem: problem.clone(),
                },
                Shape::chain(problem.horizon, n),
            ),
            parent,
            acc: vec![0.0; shape.controls * problem.controls()],
            weight: vec![0.0; shape.controls],
            path: vec![0; problem.horizon + 1],
            stats: NewtonStats::default(),
        }
    }

    /// Node controls into `out` (m per control node of `shape`) from the
    /// measured state `x0`, every scenario's plan solved from `plan` (N m).
    pub fn node_start(&mut self, shape: &Shape, x0: &[f64], plan: &[f64], out: &mut [f64]) {
        let n = x0.len();
        let m = plan.len() / self.path.len().saturating_sub(1).max(1);
        let horizon = self.path.len() - 1;
        for v in self.acc.iter_mut().chain(self.weight.iter_mut()) {
            *v = 0.0;
        }
        for leaf in shape.controls..shape.nodes() {
            let mut node = leaf;
            for k in (0..=horizon).rev() {
                self.path[k] = node;
                node = self.parent[node];
            }
            self.chain.z0.copy_from_slice(x0);
            for k in 1..=horizon {
                let src = self.path[k] * n;
                self.chain.shape.w_in[k * n..(k + 1) * n]
                    .copy_from_slice(&shape.w_in[src..src + n]);
            }
            self.chain.u.copy_from_slice(plan);
            if minimise(
                &mut self.chain,
                &mut self.stats,
                LineSearch::Halving,
                MAX_NEWTON,
            )
            .is_none()
            {
                self.chain.u.copy_from_slice(plan);
            }
            let p = shape.p[leaf];
            for k in 0..horizon {
                let node = self.path[k];
                self.weight[node] += p;
                for j in 0..m {
                    self.acc[node * m + j] += p * self.chain.u[k * m + j];
                }
            }
        }
        for node in 0..shape.controls {
            for j in 0..m {
                out[node * m + j] = self.acc[node * m + j] / self.weight[node];
            }
        }
    }
}
