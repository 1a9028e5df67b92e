//! Monte-Carlo closed-loop simulation on common random numbers
//! (docs/ALGORITHMS.md#monte-carlo-protocol, with the timing pass of Table 4.3):
//! M runs per initial state, every selected controller on the same noise,
//! in parallel, with results bit-identical whatever the number of threads.
//!
//! Work items (run m, x0 index i) are handed out in run-major order from an
//! atomic counter; each worker owns one instance of every controller. The
//! per-item costs come back over a channel and the collector reduces them in
//! item order (a small reorder buffer absorbs the out-of-order arrivals), so
//! the floating-point sums are always taken in the same order. Step 0 of a
//! run is the same call in every run from a given x0 (the controllers are
//! functions of the measured state): each worker makes it once per x0 and
//! reuses the decision, adding its fallback counts again for every run, so
//! costs and counts are exactly those of independent runs (tested); the
//! step-time histogram holds only the calls actually made. Memory stays
//! flat in M: only running sums, one histogram of step times per controller,
//! and the reorder buffer (a few items per thread) are kept.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

use crossbeam::channel;

use super::noise;
use super::stats::{StepCounts, TimeHistogram, Welford};
use super::FirstStep;
use crate::controller::{Controller, ControllerKind, ControllerOptions, Fallbacks, StageView};
use crate::error::{Error, Result};
use crate::problem::Problem;
use crate::sink::{McSummary, Sink, StepEvent};
use crate::vector::{Control, State};

/// What to simulate.
#[derive(Clone, Debug, PartialEq)]
pub struct McConfig {
    pub problem: Problem,
    /// Initial states; the noise of x0[i] is keyed by its index i.
    pub x0: Vec<State>,
    /// Runs per initial state (M).
    pub runs: usize,
    /// Closed-loop steps per run (T).
    pub steps: usize,
    pub seed: u64,
    pub controllers: Vec<ControllerKind>,
    /// Worker threads (>= 1).
    pub threads: usize,
    /// Controllers that use fewer runs (the first ones of the M), e.g. dp202.
    pub limited_runs: Vec<(ControllerKind, usize)>,
    /// The first `record_runs` runs of every x0 are also reported step by step
    /// to the sink (0: only the summaries).
    pub record_runs: usize,
    /// The options of today's methods (tree, saa).
    pub controller_options: ControllerOptions,
}

/// The Monte-Carlo settings as a front end gives them (`bench`, `reproduce`),
/// before [`McConfig::new`] validates them.
#[derive(Clone, Debug, PartialEq)]
pub struct McOptions {
    /// Runs per initial state (M >= 2: a standard error needs two).
    pub runs: usize,
    /// Closed-loop steps per run (T, 1..=10000).
    pub steps: usize,
    pub seed: u64,
    pub controllers: Vec<ControllerKind>,
    /// Worker threads (1..=256); `None`: the number of cores.
    pub threads: Option<usize>,
    /// Runs for dp202, the slowest controller (>= 2, capped at `runs`);
    /// `None`: all `runs`.
    pub dp202_runs: Option<usize>,
    /// Runs for each of today's methods (tree, saa, moments; >= 2, capped
    /// at `runs`); `None`: all `runs`.
    pub modern_runs: Option<usize>,
    /// The options of today's methods (validated here).
    pub controller_options: ControllerOptions,
}

impl McConfig {
    /// The validated configuration: the plant checked where the selected
    /// controllers need it, then every setting, before any work. Errors name
    /// the flag (`runs`, `steps`, `threads`, `dp202-runs`, ...), which the
    /// command line reports as usage errors. Nothing is recorded for a sink
    /// (`record_runs` 0).
    pub fn new(problem: Problem, x0: Vec<State>, options: McOptions) -> Result<McConfig> {
        let McOptions {
            runs,
            steps,
            seed,
            controllers,
            threads,
            dp202_runs,
            modern_runs,
            controller_options,
        } = options;
        controller_options.validate_for(&problem)?;
        crate::controller::check_controllers_with(&problem, &controllers, &controller_options)?;
        if runs < 2 {
            return Err(Error::invalid(
                "runs",
                format!("{runs} (at least 2: a standard error needs two runs)"),
            ));
        }
        if steps == 0 || steps > 10_000 {
            return Err(Error::invalid(
                "steps",
                format!("{steps} (must be between 1 and 10000)"),
            ));
        }
        let threads = match threads {
            Some(0) => return Err(Error::invalid("threads", "0 (must be at least 1)")),
            Some(t) if t > 256 => {
                return Err(Error::invalid("threads", format!("{t} (at most 256)")))
            }
            Some(t) => t,
            None => std::thread::available_parallelism().map_or(1, |n| n.get()),
        };
        let mut limited_runs = Vec::new();
        if let Some(r) = dp202_runs {
            if r < 2 {
                return Err(Error::invalid("dp202-runs", format!("{r} (at least 2)")));
            }
            limited_runs.push((ControllerKind::Dp202, r.min(runs)));
        }
        if let Some(r) = modern_runs {
            if r < 2 {
                return Err(Error::invalid("modern-runs", format!("{r} (at least 2)")));
            }
            for kind in ControllerKind::MODERN {
                limited_runs.push((kind, r.min(runs)));
            }
        }
        let config = McConfig {
            problem,
            x0,
            runs,
            steps,
            seed,
            controllers,
            threads,
            limited_runs,
            record_runs: 0,
            controller_options,
        };
        config.validate()?;
        Ok(config)
    }

    /// Checks the configuration (the problem is valid by construction): the
    /// invariants [`run`] needs, for configurations written as a literal.
    /// [`McConfig::new`] applies it after its own, stricter checks.
    pub fn validate(&self) -> Result<()> {
        if self.x0.is_empty() {
            return Err(Error::invalid("x0", "the list of initial states is empty"));
        }
        if let Some(x) = self.x0.iter().find(|x| !x.is_finite()) {
            return Err(Error::invalid("x0", format!("{x} (must be finite)")));
        }
        let n = self.problem.states();
        if let Some(x) = self.x0.iter().find(|x| x.len() != n) {
            return Err(Error::invalid(
                "x0",
                format!(
                    "{x} has {} entries, but plant '{}' has {n} states ({})",
                    x.len(),
                    self.problem.plant.name(),
                    self.problem.plant.state_names().join(", ")
                ),
            ));
        }
        crate::controller::check_supported(&self.problem, &self.controllers)?;
        if self.runs == 0 {
            return Err(Error::invalid("runs", "0 (must be at least 1)"));
        }
        if self.steps == 0 {
            return Err(Error::invalid("steps", "0 (must be at least 1)"));
        }
        if self.controllers.is_empty() {
            return Err(Error::invalid("controllers", "none selected"));
        }
        if self.threads == 0 {
            return Err(Error::invalid("threads", "0 (must be at least 1)"));
        }
        self.controller_options.validate_for(&self.problem)
    }

    /// How many runs controller `kind` does.
    pub fn runs_of(&self, kind: ControllerKind) -> usize {
        self.limited_runs
            .iter()
            .find(|(k, _)| *k == kind)
            .map_or(self.runs, |&(_, r)| r.min(self.runs))
    }
}

/// Per-controller Monte-Carlo results.
#[derive(Clone, Debug)]
pub struct ControllerResult {
    pub kind: ControllerKind,
    /// Cost statistics per x0.
    pub cost: Vec<Welford>,
    /// The first control from each x0.
    pub u0: Vec<Control>,
    /// Wall time of every controller call in the runs.
    pub step_times: TimeHistogram,
    /// Fallback counters summed over all runs.
    pub fallbacks: Fallbacks,
    /// Runs done per x0.
    pub runs: usize,
    /// Steps with events per x0, over all runs.
    pub counts: Vec<StepCounts>,
}

/// Paired differences `cost(a) - cost(b)` on the common noise, per x0.
#[derive(Clone, Debug)]
pub struct PairResult {
    pub a: ControllerKind,
    pub b: ControllerKind,
    pub diff: Vec<Welford>,
}

/// Everything a Monte-Carlo run produced.
#[derive(Clone, Debug)]
pub struct McResult {
    pub controllers: Vec<ControllerResult>,
    /// Every unordered pair (a before b in the configured order).
    pub pairs: Vec<PairResult>,
    /// Wall time of the simulation, seconds.
    pub elapsed: f64,
}

impl McResult {
    /// The result of controller `kind`, if it was run.
    pub fn controller(&self, kind: ControllerKind) -> Option<&ControllerResult> {
        self.controllers.iter().find(|c| c.kind == kind)
    }

    /// Paired difference `a - b` per x0 as (mean, stderr, n); `None` if either was not run.
    pub fn paired(&self, a: ControllerKind, b: ControllerKind) -> Option<Vec<(f64, f64, u64)>> {
        let (pair, sign) = self.pairs.iter().find_map(|p| {
            if p.a == a && p.b == b {
                Some((p, 1.0))
            } else if p.a == b && p.b == a {
                Some((p, -1.0))
            } else {
                None
            }
        })?;
        Some(
            pair.diff
                .iter()
                .map(|w| (sign * w.mean(), w.stderr(), w.count()))
                .collect(),
        )
    }
}

/// A finished item waiting for its turn: costs, step counts, recording.
type Pending = (Vec<f64>, Vec<StepCounts>, Option<Recorded>);

/// One finished work item: the run cost of each controller (NaN where the
/// controller does not do this run), and for recorded runs what the sink sees.
struct ItemResult {
    item: usize,
    costs: Vec<f64>,
    /// Per controller: its steps with events.
    counts: Vec<StepCounts>,
    recorded: Option<Recorded>,
}

/// A recorded run: every step of every controller, and the spline family's
/// value functions at the initial state.
#[derive(Default)]
struct Recorded {
    steps: Vec<StepEvent>,
    stages: Vec<(ControllerKind, Vec<StageView>)>,
}

/// Runs the Monte-Carlo simulation. `progress` is called from the collecting
/// thread with (items done, items total).
pub fn run(
    config: &McConfig,
    sink: &mut dyn Sink,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<McResult> {
    run_cancellable(config, sink, progress, &AtomicBool::new(false))
}

/// The error of a run stopped by its cancel flag.
pub fn cancelled() -> Error {
    Error::invalid("run", "cancelled before it finished")
}

/// [`run`], stopped when `cancel` becomes true: the workers take no new
/// (x0, run) item after that, and the call returns [`cancelled`]'s error
/// once the items under way have finished.
pub fn run_cancellable(
    config: &McConfig,
    sink: &mut dyn Sink,
    progress: &mut dyn FnMut(usize, usize),
    cancel: &AtomicBool,
) -> Result<McResult> {
    config.validate()?;
    sink.on_problem(&config.problem);
    let t0 = Instant::now();
    let total = config.runs * config.x0.len();
    let runs_of: Vec<usize> = config
        .controllers
        .iter()
        .map(|&k| config.runs_of(k))
        .collect();
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let (tx, rx) = channel::bounded::<Result<ItemResult>>(4 * config.threads.max(1));
    let mut collector = Collector::new(config);

    let worker_out = crossbeam::thread::scope(|scope| -> Result<Vec<WorkerStats>> {
        let mut handles = Vec::new();
        for _ in 0..config.threads {
            let tx = tx.clone();
            let (next, failed, runs_of) = (&next, &failed, &runs_of);
            handles.push(
                scope.spawn(move |_| worker(config, runs_of, next, [failed, cancel], total, tx)),
            );
        }
        drop(tx);
        let mut first_error = None;
        for msg in rx.iter() {
            match msg {
                Ok(r) => collector.accept(r, sink, &mut *progress),
                Err(e) => {
                    failed.store(true, Ordering::Relaxed);
                    first_error.get_or_insert(e);
                }
            }
        }
        let mut out = Vec::new();
        for h in handles {
            out.push(
                h.join()
                    .map_err(|_| Error::Numerical("a worker thread panicked".into()))?,
            );
        }
        if let Some(e) = first_error {
            return Err(e);
        }
        if cancel.load(Ordering::Relaxed) {
            return Err(cancelled());
        }
        Ok(out)
    })
    .map_err(|_| Error::Numerical("a worker thread panicked".into()))??;

    let controllers = controller_results(
        config,
        collector.cost,
        collector.counts,
        &worker_out,
        &runs_of,
    );
    for c in &controllers {
        let mean: Vec<f64> = c.cost.iter().map(|w| w.mean()).collect();
        let stderr: Vec<f64> = c.cost.iter().map(|w| w.stderr()).collect();
        sink.on_summary(&McSummary {
            problem: &config.problem,
            controller: c.kind,
            x0: &config.x0,
            mean_cost: &mean,
            stderr: &stderr,
        });
    }
    Ok(McResult {
        controllers,
        pairs: collector.pairs,
        elapsed: t0.elapsed().as_secs_f64(),
    })
}

/// Per controller: its reduced costs, the workers' step times and fallback
/// counts merged, and its first controls.
fn controller_results(
    config: &McConfig,
    cost: Vec<Vec<Welford>>,
    counts: Vec<Vec<StepCounts>>,
    worker_out: &[WorkerStats],
    runs_of: &[usize],
) -> Vec<ControllerResult> {
    config
        .controllers
        .iter()
        .zip(cost.into_iter().zip(counts))
        .enumerate()
        .map(|(a, (&kind, (cost, counts)))| {
            let mut step_times = TimeHistogram::default();
            let mut fallbacks = Fallbacks::default();
            for w in worker_out {
                step_times.merge(&w[a].0);
                fallbacks.add(&w[a].1);
            }
            ControllerResult {
                kind,
                cost,
                u0: first_controls(config, kind),
                step_times,
                fallbacks,
                runs: runs_of[a],
                counts,
            }
        })
        .collect()
}

/// The collecting side of [`run`]: reduces the finished items strictly in
/// item order (the reorder buffer holds the early arrivals), so that the
/// sums do not depend on the thread count.
struct Collector<'c> {
    config: &'c McConfig,
    /// Cost statistics per controller and x0.
    cost: Vec<Vec<Welford>>,
    /// Step events per controller and x0.
    counts: Vec<Vec<StepCounts>>,
    /// Every unordered pair, a before b in the configured order.
    pairs: Vec<PairResult>,
    pending: BTreeMap<usize, Pending>,
    /// Items reduced so far; the next one to reduce.
    done: usize,
}

impl<'c> Collector<'c> {
    fn new(config: &'c McConfig) -> Self {
        let nx = config.x0.len();
        let nc = config.controllers.len();
        let mut pairs: Vec<PairResult> = Vec::new();
        for a in 0..nc {
            for b in a + 1..nc {
                pairs.push(PairResult {
                    a: config.controllers[a],
                    b: config.controllers[b],
                    diff: vec![Welford::default(); nx],
                });
            }
        }
        Collector {
            config,
            cost: vec![vec![Welford::default(); nx]; nc],
            counts: vec![vec![StepCounts::default(); nx]; nc],
            pairs,
            pending: BTreeMap::new(),
            done: 0,
        }
    }

    /// Buffers one finished item, then reduces every item that is now next
    /// in order: the recorded runs to the sink, the costs into the sums.
    fn accept(
        &mut self,
        r: ItemResult,
        sink: &mut dyn Sink,
        progress: &mut dyn FnMut(usize, usize),
    ) {
        let config = self.config;
        let nx = config.x0.len();
        let nc = config.controllers.len();
        let total = config.runs * nx;
        self.pending.insert(r.item, (r.costs, r.counts, r.recorded));
        while let Some((costs, counts, recorded)) = self.pending.remove(&self.done) {
            let i = self.done % nx;
            if let Some(rec) = recorded {
                let m = (self.done / nx) as u64;
                for (kind, stages) in &rec.stages {
                    sink.on_stages(*kind, m, 0, stages);
                }
                for ev in &rec.steps {
                    sink.on_step(ev);
                }
                for (a, &kind) in config.controllers.iter().enumerate() {
                    if costs[a].is_finite() {
                        sink.on_episode_end(kind, m, costs[a]);
                    }
                }
            }
            let mut p = 0;
            for a in 0..nc {
                self.counts[a][i].add(&counts[a]);
                if costs[a].is_finite() {
                    self.cost[a][i].push(costs[a]);
                }
                for b in a + 1..nc {
                    if costs[a].is_finite() && costs[b].is_finite() {
                        self.pairs[p].diff[i].push(costs[a] - costs[b]);
                    }
                    p += 1;
                }
            }
            self.done += 1;
            progress(self.done, total);
        }
    }
}

/// Per controller: the worker's step-time histogram and fallback counters.
type WorkerStats = Vec<(TimeHistogram, Fallbacks)>;

/// One worker: its own controller instances, items from the shared counter.
// One function: the per-item loop shares the noise buffer, the cached first
// steps and the histograms across controllers, which helpers would thread through.
fn worker(
    config: &McConfig,
    runs_of: &[usize],
    next: &AtomicUsize,
    stop: [&AtomicBool; 2],
    total: usize,
    tx: channel::Sender<Result<ItemResult>>,
) -> WorkerStats {
    let mut ctrls: Vec<Box<dyn Controller>> = config
        .controllers
        .iter()
        .map(|k| k.build_with(&config.problem, &config.controller_options))
        .collect();
    let mut hists = vec![TimeHistogram::default(); ctrls.len()];
    let mut noise_buf = vec![0.0; config.steps * config.problem.states()];
    let nx = config.x0.len();
    // Step 0 of every run from x0[i] is the same call: made once per worker,
    // with its fallback counts, which are added again for every run reusing it.
    let mut first: Vec<Vec<Option<(FirstStep, Fallbacks)>>> = vec![vec![None; nx]; ctrls.len()];
    let mut reused = vec![Fallbacks::default(); ctrls.len()];
    let problem = &config.problem;
    loop {
        if stop.iter().any(|s| s.load(Ordering::Relaxed)) {
            break;
        }
        let item = next.fetch_add(1, Ordering::Relaxed);
        if item >= total {
            break;
        }
        let (m, i) = (item / nx, item % nx);
        noise::fill(
            config.seed,
            &problem.plant,
            &problem.noise,
            i,
            m as u64,
            &mut noise_buf,
        );
        let mut costs = vec![f64::NAN; ctrls.len()];
        let mut counts = vec![StepCounts::default(); ctrls.len()];
        let mut recorded = (m < config.record_runs).then(Recorded::default);
        let mut result = Ok(());
        for (a, c) in ctrls.iter_mut().enumerate() {
            if m >= runs_of[a] {
                continue;
            }
            let kind = config.controllers[a];
            if let Some(rec) = recorded.as_mut() {
                // The value functions at the initial state: one extra call.
                c.decide(&config.x0[i]);
                if let Some(st) = c.stages() {
                    rec.stages.push((kind, st.to_vec()));
                }
            }
            // Recorded runs call the controller at every step (the sink sees
            // real calls); the others share the first step.
            let shared = if recorded.is_some() {
                None
            } else if let Some((f, fb)) = first[a][i] {
                reused[a].add(&fb);
                Some(f)
            } else {
                let before = c.fallbacks();
                let t0 = Instant::now();
                let decision = c.decide(&config.x0[i]);
                let seconds = t0.elapsed().as_secs_f64();
                hists[a].push(seconds);
                let f = FirstStep { decision, seconds };
                first[a][i] = Some((f, c.fallbacks().since(&before)));
                Some(f)
            };
            let h = &mut hists[a];
            let mut steps = recorded.as_mut().map(|r| &mut r.steps);
            let count = &mut counts[a];
            let bounded = problem.is_bounded();
            let on_step = |step: super::Step| {
                count.steps += 1;
                if bounded && problem.bounds.is_active(&step.u) {
                    count.bound_active += 1;
                }
                for (j, c) in problem.constraints.iter().enumerate() {
                    if c.violated(&step.x_next) {
                        count.violations[j] += 1;
                    }
                }
                // Only calls actually made enter the time histogram.
                if step.k > 0 || shared.is_none() {
                    h.push(step.seconds);
                }
                if let Some(steps) = steps.as_mut() {
                    steps.push(StepEvent {
                        controller: kind,
                        episode: m as u64,
                        x0_index: i,
                        step: step.k,
                        x: step.x,
                        u: step.u,
                        stage_cost: step.stage_cost,
                        seconds: step.seconds,
                    });
                }
            };
            match super::run_from(c.as_mut(), &config.x0[i], &noise_buf, shared, on_step) {
                Ok(cost) => costs[a] = cost,
                Err(e) => {
                    result = Err(e);
                    break;
                }
            }
        }
        let msg = result.map(|()| ItemResult {
            item,
            costs,
            counts,
            recorded,
        });
        if tx.send(msg).is_err() {
            break;
        }
    }
    let fallbacks = ctrls.iter().zip(&reused).map(|(c, r)| {
        let mut f = c.fallbacks();
        f.add(r);
        f
    });
    hists.into_iter().zip(fallbacks).collect()
}

/// The first control each x0 gets from a fresh controller.
fn first_controls(config: &McConfig, kind: ControllerKind) -> Vec<Control> {
    let mut c = kind.build_with(&config.problem, &config.controller_options);
    config.x0.iter().map(|x| c.decide(x).u).collect()
}

/// Table 4.3's measurement: the median wall time of one controller call on
/// identical states for every controller, `repeats` calls per state.
pub fn timing_pass(
    problem: &Problem,
    options: &ControllerOptions,
    kinds: &[ControllerKind],
    states: &[State],
    repeats: usize,
) -> Vec<(ControllerKind, f64)> {
    kinds
        .iter()
        .map(|&kind| {
            let mut c = kind.build_with(problem, options);
            // Warm up: workspaces, tables, caches.
            for x in states.iter().take(3) {
                std::hint::black_box(c.decide(x));
            }
            let mut times = Vec::with_capacity(states.len() * repeats);
            for _ in 0..repeats {
                for x in states {
                    let t = Instant::now();
                    std::hint::black_box(c.decide(std::hint::black_box(x)));
                    times.push(t.elapsed().as_secs_f64());
                }
            }
            (kind, super::stats::median(&times))
        })
        .collect()
}

/// States for [`timing_pass`]: the x0's and the states `init` visits in
/// closed loop from each of them (run 0 of the common noise).
pub fn timing_states(config: &McConfig) -> Vec<State> {
    let problem = &config.problem;
    let mut init = ControllerKind::Init.build(problem);
    let mut noise_buf = vec![0.0; config.steps * problem.states()];
    let mut states = Vec::new();
    for (i, x0) in config.x0.iter().enumerate() {
        noise::fill(
            config.seed,
            &problem.plant,
            &problem.noise,
            i,
            0,
            &mut noise_buf,
        );
        let _ = super::run(init.as_mut(), x0, &noise_buf, |step| states.push(step.x));
    }
    states
}
