//! The thesis' qualitative findings (docs/ALGORITHMS.md#findings), asserted from paired
//! differences on the common noise at run counts where they are clear.
//!
//! Measured with `mpclab reproduce --runs 500 --dp202-runs 200` (seed 1):
//! every "better" finding below had |z| >= 15 there, so the 120 runs used
//! here keep |z| well above the threshold of 2; the "similar" ones differed
//! by at most 0.43 %. The two weakest findings (spline better than static at
//! sine/0.3, z = -2.2, and at shifted-sine/5, z = -4.8, at 500 runs) need
//! more runs than a test should take; `mpclab reproduce` reports them. One
//! finding did not reproduce and is asserted as measured, with what we found
//! out in `static_beats_init_at_shifted_sine_5`.

use mpclab::bench::{thesis_findings, Claim, Evidence, Finding};
use mpclab::controller::ControllerKind;
use mpclab::problem::{Plant, Problem};
use mpclab::sim::montecarlo::{self, McConfig};
use mpclab::sink::NullSink;

const RUNS: usize = 120;

fn evidence(f: &Finding, runs: usize) -> Evidence {
    let config = McConfig {
        problem: Problem::thesis(f.plant.clone(), f.sigma).unwrap(),
        x0: f.plant.x0_grid(),
        runs,
        steps: 10,
        seed: 1,
        controllers: vec![f.a, f.b],
        threads: 2,
        limited_runs: vec![],
        record_runs: 0,
        controller_options: Default::default(),
    };
    let result = montecarlo::run(&config, &mut NullSink, &mut |_, _| {}).unwrap();
    Evidence::of(f, &result).unwrap()
}

fn check(figure: &str, plant: Plant, sigma: f64) {
    let findings: Vec<Finding> = thesis_findings()
        .into_iter()
        .filter(|f| f.figure == figure && f.plant == plant && f.sigma == sigma)
        .collect();
    assert!(
        !findings.is_empty(),
        "no finding for fig {figure} {plant}/{sigma}"
    );
    for f in findings {
        let e = evidence(&f, RUNS);
        assert!(
            e.supports(f.claim),
            "fig {figure} {plant}/{sigma}: {:?} {} vs {}: {e:?} (z = {:.2})",
            f.claim,
            f.a,
            f.b,
            e.z()
        );
        if f.claim == Claim::Better {
            assert_eq!(
                e.b_better, 0,
                "fig {figure}: {} clearly better somewhere: {e:?}",
                f.b
            );
        }
    }
}

#[test]
fn fig_4_4_static_matches_init_at_small_noise_and_wins_at_larger() {
    check("4.4", Plant::sine(), 0.1);
    check("4.4", Plant::sine(), 0.3);
}

#[test]
fn fig_4_5_static_beats_init_at_shifted_sine_3() {
    check("4.5", Plant::shifted_sine(), 3.0);
}

#[test]
fn static_beats_init_at_shifted_sine_5() {
    // The thesis (Fig 4.5) found init better than static at shifted-sine/5
    // ("the grid is too coarse"). Our static DP, built as F.3-F.5 describe,
    // is about 4 % better than init there (z ~ -33 at 500 runs): with 250
    // states on [-23, 20] the grid step (0.17) is small against sigma = 5.
    // We tried one reading that could explain the thesis: (F.4) normalises
    // the discretised Gaussian by 1/sqrt(2 pi sigma), not 1/(sqrt(2 pi) sigma),
    // i.e. the masses sum to sqrt(sigma). Taken literally (100 runs)
    // it makes static 1.5 % worse than init at shifted-sine/5 and
    // keeps it better at shifted-sine/3 and sine/0.3, as the thesis found --
    // but it makes static 3x worse than init at sine/0.1, where the thesis
    // found them equal (Fig 4.4a). So it is not the explanation, and we keep
    // the normalised Gaussian. Asserted as measured, so a change shows.
    let f = Finding {
        figure: "4.5",
        plant: Plant::shifted_sine(),
        sigma: 5.0,
        a: ControllerKind::Static,
        b: ControllerKind::Init,
        claim: Claim::Better,
    };
    let e = evidence(&f, RUNS);
    assert!(e.supports(Claim::Better), "{e:?} z = {}", e.z());
}

#[test]
fn fig_4_10_spline_beats_init_on_sine() {
    for sigma in Plant::sine().sigma_sweep() {
        check("4.10", Plant::sine(), sigma);
    }
}

#[test]
fn fig_4_11_spline_beats_init_on_shifted_sine() {
    for sigma in Plant::shifted_sine().sigma_sweep() {
        check("4.11", Plant::shifted_sine(), sigma);
    }
}

#[test]
fn spline_gains_more_over_init_as_noise_grows_on_sine() {
    // "more so as sigma grows" (Figs 4.10, 4.11): relative gain per sigma.
    let gains: Vec<f64> = Plant::sine()
        .sigma_sweep()
        .iter()
        .map(|&sigma| {
            let f = Finding {
                figure: "4.10",
                plant: Plant::sine(),
                sigma,
                a: ControllerKind::Spline,
                b: ControllerKind::Init,
                claim: Claim::Better,
            };
            -evidence(&f, RUNS).relative
        })
        .collect();
    assert!(gains[0] < gains[1] && gains[1] < gains[2], "{gains:?}");
}

#[test]
fn fig_4_12_spline_ut_is_worse_than_spline_at_shifted_sine_5() {
    check("4.12", Plant::shifted_sine(), 5.0);
}

#[test]
fn fig_4_13_4_14_unscented_variants_against_init_at_sine_0_2() {
    check("4.13", Plant::sine(), 0.2);
    check("4.14", Plant::sine(), 0.2);
}

#[test]
fn fig_4_15_spline_beats_dp11_at_shifted_sine_5() {
    check("4.15", Plant::shifted_sine(), 5.0);
}

#[test]
fn fig_4_16_4_17_spline_matches_static_at_small_noise() {
    check("4.16", Plant::sine(), 0.1);
    check("4.17", Plant::shifted_sine(), 1.0);
}

#[test]
fn fig_4_18_spline_matches_dp202() {
    check("4.18", Plant::shifted_sine(), 3.0);
    check("4.18", Plant::shifted_sine(), 5.0);
}
