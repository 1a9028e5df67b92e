//! Today's methods' scalar kernels on a problem with bounds: the scalar
//! kernel solves without them; where its solution (every node's or stage's
//! control) lies in the box, that solution is a stationary point of the
//! bounded problem too and is kept, number for number; else the n-D kernel,
//! whose projected Newton iteration holds the controls in the box, solves
//! the call again (docs/ALGORITHMS.md#bounds-on-the-controls).

use super::{Controller, Decision, Fallbacks, StageView};
use crate::problem::Problem;

/// A scalar kernel and its n-D kernel with bounds.
pub struct WithinBounds {
    scalar: Box<dyn Controller>,
    nd: Box<dyn Controller>,
    /// Whether the last call was solved by the n-D kernel.
    on_nd: bool,
}

impl WithinBounds {
    /// `scalar` and `nd` built for the same bounded problem.
    pub fn new(scalar: Box<dyn Controller>, nd: Box<dyn Controller>) -> WithinBounds {
        WithinBounds {
            scalar,
            nd,
            on_nd: false,
        }
    }

    fn current(&self) -> &dyn Controller {
        if self.on_nd {
            self.nd.as_ref()
        } else {
            self.scalar.as_ref()
        }
    }
}

impl Controller for WithinBounds {
    fn name(&self) -> &'static str {
        self.scalar.name()
    }

    fn problem(&self) -> &Problem {
        self.scalar.problem()
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        let d = self.scalar.decide(x);
        let bounds = &self.scalar.problem().bounds;
        let inside = bounds.contains(&d.u)
            && self
                .scalar
                .solution()
                .or(self.scalar.plan())
                .is_none_or(|u| bounds.contains(u));
        self.on_nd = !inside;
        if inside {
            return d;
        }
        self.nd.decide(x)
    }

    fn plan(&self) -> Option<&[f64]> {
        self.current().plan()
    }

    fn solution(&self) -> Option<&[f64]> {
        self.current().solution()
    }

    fn fallbacks(&self) -> Fallbacks {
        let mut f = self.scalar.fallbacks();
        let nd = self.nd.fallbacks();
        f.dp_to_init += nd.dp_to_init;
        f.global += nd.global;
        f.infeasible += nd.infeasible;
        f
    }

    fn stages(&self) -> Option<&[StageView]> {
        self.scalar.stages()
    }
}
