//! `opt` with bounds on the control against an independent implementation
//! (tests/reference/bounded_ref.py: mpc_ref.py's opt, a different
//! discretisation, its minimisation restricted to the successors the bounds
//! reach), stored in tests/reference/data/bounded-opt.json.
//!
//! The reference's errors are O(h^2) on its 8001-point grid; with the bound
//! active its minimum sits on the interval's end, where it interpolates Q
//! linearly. Measured over the 23 states: |du| <= 1.8e-6 and relative
//! |d J_0| <= 7e-7. Tolerances 5e-5 and 2e-6.

use mpclab::controller::ControllerKind;
use mpclab::problem::{Bounds, Plant, Problem};
use serde_json::Value;

#[test]
fn bounded_opt_agrees_with_the_independent_reference() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/reference/data/bounded-opt.json"
    );
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut checked = 0;
    let mut on_bound = 0;
    for case in doc["cases"].as_array().unwrap() {
        let plant = Plant::resolve(case["plant"].as_str().unwrap()).unwrap();
        let sigma = case["sigma"].as_f64().unwrap();
        let (lo, hi) = (case["lo"].as_f64().unwrap(), case["hi"].as_f64().unwrap());
        assert_eq!(case["clamped_in_build"].as_u64(), Some(0), "{case}");
        let problem = Problem::thesis(plant, sigma)
            .unwrap()
            .with_bounds(Bounds::new(&[lo], &[hi], &["u"]).unwrap())
            .unwrap();
        let mut opt = ControllerKind::Opt.build(&problem);
        for r in case["results"].as_array().unwrap() {
            let x = r["x"].as_f64().unwrap();
            let d = opt.decide(&[x]);
            let (u_ref, v_ref) = (r["u"].as_f64().unwrap(), r["value"].as_f64().unwrap());
            let ctx = format!("{} sigma {sigma} u in [{lo}, {hi}] x {x}", case["plant"]);
            assert!((lo..=hi).contains(&d.u[0]), "{ctx}: {}", d.u[0]);
            assert!(
                (d.u[0] - u_ref).abs() < 5e-5,
                "{ctx}: u {} vs {u_ref}",
                d.u[0]
            );
            let v = d.value.unwrap();
            assert!(
                (v - v_ref).abs() < 2e-6 * v_ref.abs(),
                "{ctx}: J0 {v} vs {v_ref}"
            );
            if u_ref == lo || u_ref == hi {
                on_bound += 1;
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 23);
    assert!(
        on_bound >= 10,
        "only {on_bound} states with the bound active"
    );
}
