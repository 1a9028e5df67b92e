//! Controllers: one trait, one factory by name, one file per controller.
//!
//! Every controller maps a measured state to a control for the [`Problem`] it
//! was built for (model predictive control: it solves the N-step problem from
//! the measured state and returns the first control). Each holds its own
//! workspace, so a call allocates nothing after the first.

pub mod bounded;
mod cache;
mod dp11;
mod dp202;
pub mod grid;
pub mod grid_nd;
pub mod init;
pub mod modern;
pub mod nd;
pub mod newton;
pub mod opt;
pub mod opt_nd;
mod spline;
pub mod starts;
pub mod static_dp;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::problem::Problem;
use crate::vector::{Control, State};
use grid_nd::Method;

pub use dp11::Dp11;
pub use dp202::Dp202;
pub use grid::{GridDp, OnGrid};
pub use init::{Continuation, Init, InitStats};
pub use modern::{ControllerOptions, Moments, NewtonStats, Saa, Tree, TreeBeyond, TreeWeights};
pub use spline::{ExpectationRule, SplineDp, StageView};
pub use static_dp::{StaticDp, StaticTable};

/// What a controller decided at one measured state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Decision {
    /// The control to apply (always finite), m entries.
    pub u: Control,
    /// The controller's own estimate of the N-step expected cost from this
    /// state, where it has one (`init`: the approximation (4.6)).
    pub value: Option<f64>,
}

/// Counters of numerical trouble, cumulative over the controller's life.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Fallbacks {
    /// Continuation steps that failed at the fixed 0.01 step and were retried
    /// with halved steps (docs/ALGORITHMS.md#safeguards).
    pub halved_steps: u64,
    /// Calls where the continuation path folded and the global minimiser of
    /// the noise-free N-step cost was used instead (docs/ALGORITHMS.md#safeguards).
    pub global: u64,
    /// Calls where the controller's own solve failed and `init`'s control was
    /// applied instead: a DP stage failed numerically (degenerate grid, spline
    /// fit), or the Newton iteration of `tree`, `saa` or `moments` did not
    /// reach its stationarity tolerance.
    pub dp_to_init: u64,
    /// Calls at a state beyond the controller's offline table: `static`
    /// holds the control of its outermost grid state there, `opt` found its
    /// optimal successor on the border of its successor range and used the
    /// best control inside it. Never silent: counted and reported.
    pub out_of_range: u64,
    /// Calls of tree, saa or moments whose chance constraints could not be
    /// met at every scenario, sample or stage and that solved the soft form
    /// instead (docs/ALGORITHMS.md#state-constraints-in-the-controllers).
    pub infeasible: u64,
}

impl Fallbacks {
    /// Events that changed the computed control path: global minimiser and
    /// DP-to-init fallbacks. Halved steps reach the same solution and are
    /// reported separately.
    pub fn total(&self) -> u64 {
        self.global + self.dp_to_init
    }

    /// Adds another counter set to this one.
    pub fn add(&mut self, other: &Fallbacks) {
        self.halved_steps += other.halved_steps;
        self.global += other.global;
        self.dp_to_init += other.dp_to_init;
        self.out_of_range += other.out_of_range;
        self.infeasible += other.infeasible;
    }

    /// The events counted since `before` (an earlier reading of the same counters).
    pub fn since(&self, before: &Fallbacks) -> Fallbacks {
        Fallbacks {
            halved_steps: self.halved_steps - before.halved_steps,
            global: self.global - before.global,
            dp_to_init: self.dp_to_init - before.dp_to_init,
            out_of_range: self.out_of_range - before.out_of_range,
            infeasible: self.infeasible - before.infeasible,
        }
    }
}

/// Checks, before any work, that the plant is finite and (scalar form) twice
/// differentiable where the states of `problem` go. For the thesis' form:
/// over the `static` controller's state range (the plant's initial states
/// and target, one step of the drift, three noise standard deviations;
/// [`static_dp::grid_ranges`]), a sampling check
/// ([`crate::plant::Expr::check_on`]). For any other plant: `f` and its
/// derivatives finite at every initial state and at the target, with the
/// target control. A state that leaves the domain during a run is still
/// checked, by the closed loop. [`check_controllers`] adds what particular
/// controllers need.
pub fn check_plant(problem: &Problem) -> Result<()> {
    if !problem.plant.is_scalar_affine() {
        return check_model(problem);
    }
    let ((lo, hi), _) = static_dp::grid_ranges(problem);
    if !(lo.is_finite() && hi.is_finite()) {
        return Err(Error::Plant(format!(
            "plant '{}': f0 = {} is not finite near its initial states",
            problem.plant.name(),
            problem.plant.f0_source()
        )));
    }
    problem.plant.check_on(lo, hi)
}

/// [`check_plant`] for a plant in several dimensions.
fn check_model(problem: &Problem) -> Result<()> {
    let plant = &problem.plant;
    let (n, m) = (plant.states(), plant.controls());
    let d = n + m;
    let (mut f, mut jac, mut hess) = (vec![0.0; n], vec![0.0; n * d], vec![0.0; n * d * d]);
    let u = problem.cost.u_ref();
    let mut points: Vec<State> = plant.x0_grid();
    points.push(State::from_slice(problem.cost.x_ref()));
    for x in &points {
        plant.derivs(x, u, &mut f, &mut jac, &mut hess);
        if !(f.iter().chain(&jac).chain(&hess).all(|v| v.is_finite())) {
            return Err(Error::Plant(format!(
                "plant '{}': f or its derivatives are not finite at x = {x}, u = {} ({})",
                plant.name(),
                Control::from_slice(u),
                plant.formula()
            )));
        }
    }
    Ok(())
}

/// [`check_plant`], that every controller of `kinds` supports the problem
/// ([`ControllerKind::supports`]), and `opt`'s wider grid when `opt` is
/// among `kinds`.
pub fn check_controllers(problem: &Problem, kinds: &[ControllerKind]) -> Result<()> {
    check_controllers_with(problem, kinds, &ControllerOptions::default())
}

/// [`check_controllers`] for controllers built with `options` (the size of
/// static's table in several dimensions).
pub fn check_controllers_with(
    problem: &Problem,
    kinds: &[ControllerKind],
    options: &ControllerOptions,
) -> Result<()> {
    check_supported(problem, kinds)?;
    check_plant(problem)?;
    if kinds.contains(&ControllerKind::Static) && !problem.is_thesis_form() {
        let config = grid_nd::static_nd::StaticNdConfig::new(
            options
                .static_points
                .unwrap_or(grid_nd::static_nd::STATIC_POINTS),
            problem.controls(),
        );
        grid_nd::static_nd::table_for(problem, config)?;
    }
    if kinds.contains(&ControllerKind::Opt) {
        if problem.is_thesis_form() {
            opt::check_domain(problem)?;
        } else {
            // Builds (and caches) the table: a plant not finite on its grid
            // is an error here, before any work, not a panic later.
            opt_nd::try_table_for(problem)?;
        }
    }
    Ok(())
}

/// That every controller of `kinds` supports `problem`, else an error that
/// says which problems each unsupported one takes and which controllers
/// take this one.
pub fn check_supported(problem: &Problem, kinds: &[ControllerKind]) -> Result<()> {
    let Some(&bad) = kinds.iter().find(|k| k.supports(problem).is_err()) else {
        return Ok(());
    };
    let why = bad.supports(problem).err().unwrap_or_default();
    let usable: Vec<&str> = ControllerKind::ALL
        .iter()
        .filter(|k| k.supports(problem).is_ok())
        .map(|k| k.name())
        .collect();
    Err(Error::invalid(
        "controllers",
        format!(
            "{} does not run on plant '{}' ({}): {why}. Controllers for this problem: {}",
            bad.name(),
            problem.plant.name(),
            dims_label(problem),
            usable.join(", ")
        ),
    ))
}

/// `2 states (cA, cB), 1 control (u)`.
pub fn dims_label(problem: &Problem) -> String {
    let plant = &problem.plant;
    let (n, m) = (plant.states(), plant.controls());
    format!(
        "{n} state{} ({}), {m} control{} ({})",
        if n == 1 { "" } else { "s" },
        plant.state_names().join(", "),
        if m == 1 { "" } else { "s" },
        plant.control_names().join(", ")
    )
}

/// A model predictive controller for one [`Problem`].
pub trait Controller: Send {
    /// The controller's name (as in [`ControllerKind::name`]).
    fn name(&self) -> &'static str;
    /// The problem it was built for.
    fn problem(&self) -> &Problem;
    /// Solves the N-step problem from the measured state `x` (finite, n
    /// entries) and returns the first control.
    fn decide(&mut self, x: &[f64]) -> Decision;
    /// `init`'s whole control sequence `U` of the last call, for the
    /// controllers that compute it (init, the spline family, dp11, dp202, and
    /// tree, saa and moments, which start their Newton iteration from it):
    /// `N m` numbers, stage by stage (`u_0` first, m entries each).
    fn plan(&self) -> Option<&[f64]> {
        None
    }
    /// The controller's own optimised controls of the last call, for the
    /// methods that optimise more than init's sequence: `tree` one per node
    /// ([`Tree::node_controls`]), `saa` and `moments` their open-loop
    /// sequence, m numbers per node or stage. On a fallback, init's plan in
    /// the same layout.
    fn solution(&self) -> Option<&[f64]> {
        None
    }
    /// Numerical-trouble counters since construction.
    fn fallbacks(&self) -> Fallbacks;
    /// The per-stage grids and value functions of the last call (spline family).
    fn stages(&self) -> Option<&[StageView]> {
        None
    }
    /// The same for the grid methods in several dimensions: the grid's
    /// coordinates and each stage's tensor grid and `J_k` on it.
    fn stages_nd(&self) -> Option<(&opt_nd::Frame, &[grid_nd::StageNd])> {
        None
    }
}

/// The controllers by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    Init,
    Spline,
    SplineUt,
    SplineUtScaled,
    Dp11,
    Dp202,
    Static,
    /// Multi-stage MPC on a scenario tree (do-mpc), not in the thesis.
    Tree,
    /// Sample-average (scenario) MPC, not in the thesis.
    Saa,
    /// Open-loop moment propagation by the unscented transform (GRAMPC-S), not in the thesis.
    Moments,
    /// The reference optimum (not in the thesis): exact N-step stochastic MPC.
    Opt,
}

impl ControllerKind {
    /// Every controller, in report order: the thesis' seven, today's three
    /// methods, then the reference optimum.
    pub const ALL: [ControllerKind; 11] = [
        ControllerKind::Init,
        ControllerKind::Spline,
        ControllerKind::SplineUt,
        ControllerKind::SplineUtScaled,
        ControllerKind::Dp11,
        ControllerKind::Dp202,
        ControllerKind::Static,
        ControllerKind::Tree,
        ControllerKind::Saa,
        ControllerKind::Moments,
        ControllerKind::Opt,
    ];

    /// The thesis' seven controllers.
    pub const THESIS: [ControllerKind; 7] = [
        ControllerKind::Init,
        ControllerKind::Spline,
        ControllerKind::SplineUt,
        ControllerKind::SplineUtScaled,
        ControllerKind::Dp11,
        ControllerKind::Dp202,
        ControllerKind::Static,
    ];

    /// Today's methods (docs/ALGORITHMS.md#todays-methods).
    pub const MODERN: [ControllerKind; 3] = [
        ControllerKind::Tree,
        ControllerKind::Saa,
        ControllerKind::Moments,
    ];

    /// Whether this is one of today's methods (tree, saa, moments).
    pub fn is_modern(self) -> bool {
        ControllerKind::MODERN.contains(&self)
    }

    /// The name used on the command line, in the TUI and in reports.
    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Init => "init",
            ControllerKind::Spline => "spline",
            ControllerKind::SplineUt => "spline-ut",
            ControllerKind::SplineUtScaled => "spline-ut-scaled",
            ControllerKind::Dp11 => "dp11",
            ControllerKind::Dp202 => "dp202",
            ControllerKind::Static => "static",
            ControllerKind::Tree => "tree",
            ControllerKind::Saa => "saa",
            ControllerKind::Moments => "moments",
            ControllerKind::Opt => "opt",
        }
    }

    /// Parses a controller name.
    pub fn from_name(name: &str) -> Result<ControllerKind> {
        ControllerKind::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| Error::Unknown {
                kind: "controller",
                name: name.to_string(),
                expected: ControllerKind::ALL.map(|k| k.name()).join(", "),
            })
    }

    /// The problems this controller runs on: `Err` says which it takes. The
    /// thesis' grid controllers (spline family, dp11, dp202, static) are
    /// written for its scalar form; init, tree, saa and moments run in any
    /// dimension; opt in up to two states and two controls.
    pub fn supports(self, problem: &Problem) -> std::result::Result<(), String> {
        use ControllerKind::*;
        if problem.is_thesis_form() {
            return Ok(());
        }
        let (n, m) = (problem.states(), problem.controls());
        match self {
            Spline | SplineUt | SplineUtScaled | Dp11 | Dp202
                if n <= grid_nd::MAX_STATES && m <= n =>
            {
                Ok(())
            }
            Spline | SplineUt | SplineUtScaled | Dp11 | Dp202 => Err(format!(
                "its adaptive grid is a tensor grid in up to {} states, with at most as many controls",
                grid_nd::MAX_STATES
            )),
            Static if n <= grid_nd::MAX_STATES && m <= grid_nd::MAX_CONTROLS => Ok(()),
            Static => Err(format!(
                "its offline table is a tensor grid in up to {} states and {} controls",
                grid_nd::MAX_STATES,
                grid_nd::MAX_CONTROLS
            )),
            Init | Tree | Saa => Ok(()),
            Moments if problem.states() <= nd::moments::MAX_STATES => Ok(()),
            Moments => Err(format!(
                "its moment map's exact Hessian is taken in n + n(n+1)/2 + m variables, for up to {} states",
                nd::moments::MAX_STATES
            )),
            Opt if problem.states() <= 2 && problem.controls() <= 2 => Ok(()),
            Opt => Err("its exact DP is tabulated on a tensor grid, for up to 2 states and 2 controls".into()),
        }
    }

    /// The execution time relative to init measured in the thesis (Table 4.3),
    /// where it was measured.
    pub fn thesis_relative_time(self) -> Option<f64> {
        match self {
            ControllerKind::Init => Some(1.0),
            ControllerKind::Spline => Some(2.51),
            ControllerKind::Dp11 => Some(1.04),
            ControllerKind::Dp202 => Some(31.72),
            _ => None,
        }
    }

    /// Builds the controller for `problem` with the default options.
    /// `static` builds (or takes from the process-wide cache) its table here.
    pub fn build(self, problem: &Problem) -> Box<dyn Controller> {
        self.build_with(problem, &ControllerOptions::default())
    }

    /// Builds the controller for `problem` with `options` (validated ranges,
    /// [`ControllerOptions::validate`]): init and every controller built on
    /// its solution follow the homotopy path with `options.init_continuation`;
    /// the other options are today's methods' own.
    pub fn build_with(self, problem: &Problem, options: &ControllerOptions) -> Box<dyn Controller> {
        if !problem.is_thesis_form() {
            return self.build_nd(problem, options);
        }
        let scheme = options.init_continuation;
        let spline = |rule| -> Box<dyn Controller> {
            Box::new(OnGrid::with_continuation(
                problem,
                SplineDp::new(problem, rule),
                scheme,
            ))
        };
        match self {
            // State constraints: the n-D kernels, which take them.
            ControllerKind::Init if problem.has_soft_constraints() => {
                self.build_nd(problem, options)
            }
            ControllerKind::Tree | ControllerKind::Saa | ControllerKind::Moments
                if !problem.constraints.is_empty() =>
            {
                self.build_nd(problem, options)
            }
            ControllerKind::Init => Box::new(Init::with_continuation(problem, scheme)),
            ControllerKind::Spline => spline(ExpectationRule::Exact),
            ControllerKind::SplineUt => spline(ExpectationRule::Unscented),
            ControllerKind::SplineUtScaled => spline(ExpectationRule::ScaledUnscented),
            ControllerKind::Dp11 => Box::new(OnGrid::with_continuation(
                problem,
                Dp11::new(problem),
                scheme,
            )),
            ControllerKind::Dp202 => {
                Box::new(OnGrid::with_continuation(problem, Dp202::default(), scheme))
            }
            ControllerKind::Static => Box::new(StaticDp::new(problem)),
            ControllerKind::Tree | ControllerKind::Saa | ControllerKind::Moments
                if problem.is_bounded() =>
            {
                let scalar = self.build_scalar_modern(problem, options);
                let nd = self.build_nd(problem, options);
                Box::new(bounded::WithinBounds::new(scalar, nd))
            }
            ControllerKind::Tree | ControllerKind::Saa | ControllerKind::Moments => {
                self.build_scalar_modern(problem, options)
            }
            ControllerKind::Opt => Box::new(opt::Opt::new(problem)),
        }
    }
}

impl ControllerKind {
    /// The scalar kernel of tree, saa or moments.
    fn build_scalar_modern(
        self,
        problem: &Problem,
        options: &ControllerOptions,
    ) -> Box<dyn Controller> {
        match self {
            ControllerKind::Tree => Box::new(Tree::new(problem, options)),
            ControllerKind::Saa => Box::new(Saa::new(problem, options)),
            _ => Box::new(Moments::new(problem, options)),
        }
    }

    /// The n-dimensional kernel of a controller for any problem it
    /// supports, also one of the thesis' form (where
    /// [`ControllerKind::build_with`] takes the scalar kernel): the tests
    /// hold the two against each other. Panics for an unsupported problem
    /// ([`ControllerKind::supports`]), and for `static` where its table
    /// cannot be built ([`check_controllers_with`] says so first).
    pub fn build_nd(self, problem: &Problem, options: &ControllerOptions) -> Box<dyn Controller> {
        match self {
            ControllerKind::Init => Box::new(nd::InitNd::new(problem)),
            ControllerKind::Tree => Box::new(nd::TreeNd::new(problem, options)),
            ControllerKind::Saa => Box::new(nd::SaaNd::new(problem, options)),
            ControllerKind::Moments => Box::new(nd::MomentsNd::new(problem, options)),
            ControllerKind::Opt => Box::new(opt_nd::OptNd::new(problem)),
            ControllerKind::Spline => grid_nd_of(problem, Method::Spline(ExpectationRule::Exact)),
            ControllerKind::SplineUt => {
                grid_nd_of(problem, Method::Spline(ExpectationRule::Unscented))
            }
            ControllerKind::SplineUtScaled => {
                grid_nd_of(problem, Method::Spline(ExpectationRule::ScaledUnscented))
            }
            ControllerKind::Dp11 => grid_nd_of(problem, Method::Dp11),
            ControllerKind::Static => {
                let config = grid_nd::static_nd::StaticNdConfig::new(
                    options
                        .static_points
                        .unwrap_or(grid_nd::static_nd::STATIC_POINTS),
                    problem.controls(),
                );
                let table = grid_nd::static_nd::table_for(problem, config)
                    .expect("check_controllers builds static's table before any controller");
                Box::new(grid_nd::static_nd::StaticNd::new(problem, table))
            }
            ControllerKind::Dp202 => {
                grid_nd_of(problem, Method::dp202(problem, options.dp202_points))
            }
        }
    }
}

fn grid_nd_of(problem: &Problem, method: grid_nd::Method) -> Box<dyn Controller> {
    Box::new(grid_nd::GridNd::new(problem, method))
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ControllerKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        ControllerKind::from_name(s)
    }
}

/// Builds a controller by its name (`init`, `spline`, ...; docs/ALGORITHMS.md).
pub fn build(name: &str, problem: &Problem) -> Result<Box<dyn Controller>> {
    Ok(ControllerKind::from_name(name)?.build(problem))
}

/// Whether `(v, u)` beats the incumbent `(best_v, best_u)` in a discrete
/// minimisation: a lower value, ties to the smallest |u|, then the smallest u.
#[inline]
pub(crate) fn better(v: f64, u: f64, best_v: f64, best_u: f64) -> bool {
    v < best_v
        || (v == best_v && (u.abs() < best_u.abs() || (u.abs() == best_u.abs() && u < best_u)))
}
