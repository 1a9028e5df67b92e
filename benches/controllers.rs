//! One MPC step of each controller from the thesis' x0 grid (sine/0.2 and
//! shifted-sine/3; today's methods at their defaults: tree with robust
//! horizon 1, saa with 32 samples, moments), plus the static table build and look-up, and the price of
//! a plant given as an expression: `init` on the thesis' sine written in a
//! plant file (`step-expr/sine/0.2`) against the built-in's hand-derived f0
//! (`step/sine/0.2/init`).
//!
//! Each iteration is one controller call at the next state of the 11-point
//! grid, so a median is the per-step time averaged over the grid. Beside
//! them, the plants in two dimensions (`step-nd/<plant>/<controller>`, over
//! each plant's x0 grid) and opt's table build there (`opt-nd/build/<plant>`).
//! Run: `cargo bench --bench controllers`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};

use mpclab::controller::opt_nd::{OptNdConfig, OptNdTable};
use mpclab::controller::{Continuation, ControllerKind, ControllerOptions, StaticTable};
use mpclab::problem::{Plant, Problem};

/// One benchmark group: each of `kinds` on `problem`, one call per
/// iteration at the next state of `grid`.
fn step_group(
    c: &mut Criterion,
    name: String,
    problem: &Problem,
    kinds: &[ControllerKind],
    scheme: Continuation,
) {
    let grid = problem.plant.x0_values();
    let mut group = c.benchmark_group(name);
    group.warm_up_time(Duration::from_millis(500));
    group.measurement_time(Duration::from_secs(3));
    for &kind in kinds {
        let mut ctrl = kind.build_with(
            problem,
            &ControllerOptions {
                init_continuation: scheme,
                ..ControllerOptions::default()
            },
        );
        let mut i = 0;
        group.bench_function(BenchmarkId::from_parameter(kind.name()), |b| {
            b.iter(|| {
                i = (i + 1) % grid.len();
                black_box(ctrl.decide(&[black_box(grid[i])]))
            })
        });
    }
    group.finish();
}

fn mpc_step(c: &mut Criterion) {
    for (plant, sigma) in [(Plant::sine(), 0.2), (Plant::shifted_sine(), 3.0)] {
        let name = format!("step/{plant}/{sigma}");
        let problem = Problem::thesis(plant, sigma).expect("thesis problem");
        step_group(
            c,
            name,
            &problem,
            &ControllerKind::ALL,
            Continuation::Adaptive,
        );
    }
}

/// The controllers built on init's solution with the thesis' literal
/// fixed-step continuation: the "before" of the adaptive scheme, measured in
/// the same run.
fn fixed_step(c: &mut Criterion) {
    let kinds = [
        ControllerKind::Init,
        ControllerKind::Spline,
        ControllerKind::Dp11,
        ControllerKind::Dp202,
    ];
    for (plant, sigma) in [(Plant::sine(), 0.2), (Plant::shifted_sine(), 3.0)] {
        let name = format!("step-fixed/{plant}/{sigma}");
        let problem = Problem::thesis(plant, sigma).expect("thesis problem");
        step_group(c, name, &problem, &kinds, Continuation::Fixed);
    }
}

fn expression_plant(c: &mut Criterion) {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/plants/sine-as-a-file.toml"
    );
    let plant = Plant::from_file(std::path::Path::new(path)).expect("plant file");
    let problem = Problem::thesis(plant, 0.2).expect("problem");
    let kinds = [ControllerKind::Init, ControllerKind::Spline];
    step_group(
        c,
        "step-expr/sine/0.2".to_string(),
        &problem,
        &kinds,
        Continuation::Adaptive,
    );
}

/// Every controller that runs on the plants in two dimensions, one call per
/// iteration at the next state of the plant's x0 grid (opt's table built
/// before the measurement).
fn nd_step(c: &mut Criterion) {
    for name in ["reactor", "pendulum", "sine-chain", "sine-pair"] {
        let problem =
            Problem::of_plant(Plant::from_name(name).expect("shipped plant")).expect("its problem");
        let grid = problem.plant.x0_grid();
        let mut group = c.benchmark_group(format!("step-nd/{name}"));
        group.warm_up_time(Duration::from_millis(500));
        group.measurement_time(Duration::from_secs(3));
        for kind in ControllerKind::ALL
            .into_iter()
            .filter(|k| k.supports(&problem).is_ok())
        {
            let mut ctrl = kind.build(&problem);
            let mut i = 0;
            group.bench_function(BenchmarkId::from_parameter(kind.name()), |b| {
                b.iter(|| {
                    i = (i + 1) % grid.len();
                    black_box(ctrl.decide(black_box(&grid[i])))
                })
            });
        }
        group.finish();
    }
}

/// opt's table in two dimensions at its default grid.
fn nd_opt_build(c: &mut Criterion) {
    let mut group = c.benchmark_group("opt-nd/build");
    group.sample_size(10);
    group.warm_up_time(Duration::from_millis(1));
    group.measurement_time(Duration::from_secs(1));
    for name in ["reactor", "pendulum", "sine-chain", "sine-pair"] {
        let problem =
            Problem::of_plant(Plant::from_name(name).expect("shipped plant")).expect("its problem");
        group.bench_function(name, |b| {
            b.iter(|| {
                black_box(OptNdTable::build(
                    black_box(&problem),
                    &OptNdConfig::default(),
                ))
            })
        });
    }
    group.finish();
}

fn static_table(c: &mut Criterion) {
    let problem = Problem::thesis(Plant::sine(), 0.2).expect("thesis problem");
    let mut group = c.benchmark_group("static");
    group.sample_size(20);
    group.bench_function("build/sine/0.2", |b| {
        b.iter(|| black_box(StaticTable::build(black_box(&problem))))
    });
    let table = StaticTable::build(&problem);
    let grid = Plant::sine().x0_values();
    let mut i = 0;
    group.bench_function("lookup/sine/0.2", |b| {
        b.iter(|| {
            i = (i + 1) % grid.len();
            black_box(table.control(black_box(grid[i])))
        })
    });
    group.finish();
}

criterion_group!(
    benches,
    mpc_step,
    fixed_step,
    expression_plant,
    static_table,
    nd_step,
    nd_opt_build
);
criterion_main!(benches);
