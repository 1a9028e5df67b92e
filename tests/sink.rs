//! The Monte-Carlo run reports to a sink: recorded runs step by step, in
//! item order, and the summaries; recording changes no number.

use mpclab::controller::{ControllerKind, StageView};
use mpclab::problem::{Plant, Problem};
use mpclab::sim::montecarlo::{self, McConfig};
use mpclab::sink::{McSummary, NullSink, Sink, StepEvent};

#[derive(Default)]
struct Collect {
    problems: usize,
    steps: Vec<StepEvent>,
    stages: Vec<(ControllerKind, usize)>,
    ends: Vec<(ControllerKind, u64, f64)>,
    summaries: Vec<(ControllerKind, Vec<f64>)>,
}

impl Sink for Collect {
    fn on_problem(&mut self, _: &Problem) {
        self.problems += 1;
    }
    fn on_step(&mut self, e: &StepEvent) {
        self.steps.push(*e);
    }
    fn on_stages(&mut self, c: ControllerKind, _: u64, _: usize, s: &[StageView]) {
        self.stages.push((c, s.len()));
    }
    fn on_episode_end(&mut self, c: ControllerKind, e: u64, cost: f64) {
        self.ends.push((c, e, cost));
    }
    fn on_summary(&mut self, s: &McSummary<'_>) {
        self.summaries.push((s.controller, s.mean_cost.to_vec()));
    }
}

fn config(record_runs: usize) -> McConfig {
    McConfig {
        problem: Problem::thesis(Plant::sine(), 0.2).unwrap(),
        x0: mpclab::vector::scalars(&[-1.0, 0.4]),
        runs: 6,
        steps: 10,
        seed: 3,
        controllers: vec![ControllerKind::Init, ControllerKind::Spline],
        threads: 2,
        limited_runs: vec![],
        record_runs,
        controller_options: Default::default(),
    }
}

#[test]
fn recorded_runs_reach_the_sink_in_order() {
    let mut sink = Collect::default();
    let with = montecarlo::run(&config(2), &mut sink, &mut |_, _| {}).unwrap();
    let without = montecarlo::run(&config(0), &mut NullSink, &mut |_, _| {}).unwrap();
    assert_eq!(sink.problems, 1);
    // 2 runs x 2 x0 x 2 controllers x 10 steps
    assert_eq!(sink.steps.len(), 80);
    // item order: run 0 (x0 0, x0 1), then run 1; within an item controller by controller, step by step
    let first = &sink.steps[..20];
    assert!(first.iter().all(|e| e.episode == 0 && e.x0_index == 0));
    assert!(first[..10]
        .iter()
        .all(|e| e.controller == ControllerKind::Init));
    assert!(first[..10].iter().enumerate().all(|(k, e)| e.step == k));
    assert_eq!(first[0].x.first(), -1.0);
    assert!(sink.steps[40..].iter().all(|e| e.episode == 1));
    // the spline family's value functions at the initial state, N + 1 stages
    assert_eq!(sink.stages.len(), 4);
    assert!(sink
        .stages
        .iter()
        .all(|&(c, n)| c == ControllerKind::Spline && n == 6));
    assert_eq!(sink.ends.len(), 8);
    // summaries agree with the result, and recording changed nothing
    assert_eq!(sink.summaries.len(), 2);
    for (kind, mean) in &sink.summaries {
        let w = with.controller(*kind).unwrap();
        let o = without.controller(*kind).unwrap();
        let m: Vec<f64> = w.cost.iter().map(|c| c.mean()).collect();
        let mo: Vec<f64> = o.cost.iter().map(|c| c.mean()).collect();
        assert_eq!(&m, mean);
        assert_eq!(m, mo, "{kind}: recording changed the numbers");
    }
}
