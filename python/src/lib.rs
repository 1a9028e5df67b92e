//! `mpclab._mpclab`: the Python side of the library. Every number comes from
//! the `mpclab` crate through the entry points the command line uses (the
//! flags of [`mpclab::embed`], [`mpclab::control::ControlSession`],
//! [`mpclab::sim::closed_loop`], [`mpclab::bench::run_case_cancellable`]);
//! this file only converts between Python objects and those calls.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, MutexGuard, TryLockError};
use std::time::Duration;

use numpy::ndarray::Array2;
use numpy::{
    IntoPyArray, PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyFloatingPointError, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyFloat};

use mpclab::control::{ControlReport, ControlSession, Rows};
use mpclab::embed::{BenchFlags, MethodFlags, ProblemFlags, METHOD_FLAGS};
use mpclab::problem::Problem;
use mpclab::vector::MAX_STATES;
use mpclab::{ControllerKind, Error};

/// The library's error as the Python exception of its kind, with the
/// command line's message: bad input is a `ValueError`.
fn py_err(e: Error) -> PyErr {
    let text = e.to_string();
    match e {
        Error::Invalid { .. } | Error::Unknown { .. } | Error::Plant(_) => {
            PyValueError::new_err(text)
        }
        Error::NonFinite { .. } => PyFloatingPointError::new_err(text),
        Error::Io { .. } => PyOSError::new_err(text),
        Error::Spline(_) | Error::Numerical(_) => PyRuntimeError::new_err(text),
    }
}

/// The problem flags' names (with `_`), beside the controllers' options.
const PROBLEM_FLAGS: [&str; 9] = [
    "sigma",
    "noise_cov",
    "a",
    "c",
    "horizon",
    "u_min",
    "u_max",
    "epsilon",
    "penalty",
];

/// The flags of a Python call: `flags` maps a flag's name to its text as the
/// command line takes it (the Python layer writes numbers with `repr`, which
/// reads back to the same double).
fn flags_of(
    plant: &Plant,
    flags: Option<&Bound<'_, PyDict>>,
) -> PyResult<(ProblemFlags, MethodFlags)> {
    let mut problem = ProblemFlags {
        given: Some(plant.inner.clone()),
        ..ProblemFlags::default()
    };
    let mut methods = MethodFlags::default();
    let Some(flags) = flags else {
        return Ok((problem, methods));
    };
    for (k, v) in flags.iter() {
        let key: String = k.extract()?;
        if v.is_none() {
            continue;
        }
        let text: String = v.extract()?;
        let number = |what: &'static str| -> PyResult<f64> {
            text.trim()
                .parse::<f64>()
                .map_err(|_| py_err(Error::invalid(what, format!("'{text}' is not a number"))))
        };
        match key.as_str() {
            "sigma" => problem.sigma = Some(text),
            "noise_cov" => problem.noise_cov = Some(text),
            "u_min" => problem.u_min = Some(text),
            "u_max" => problem.u_max = Some(text),
            "a" => problem.a = Some(number("a")?),
            "c" => problem.c = Some(number("c")?),
            "epsilon" => problem.epsilon = Some(number("epsilon")?),
            "penalty" => problem.penalty = Some(number("penalty")?),
            "horizon" => {
                problem.horizon = Some(text.trim().parse::<usize>().map_err(|_| {
                    py_err(Error::invalid(
                        "horizon",
                        format!("'{text}' is not a non-negative whole number"),
                    ))
                })?)
            }
            name if METHOD_FLAGS.contains(&name) => methods.set(name, &text).map_err(py_err)?,
            other => {
                let expected: Vec<&str> =
                    PROBLEM_FLAGS.iter().chain(&METHOD_FLAGS).copied().collect();
                return Err(py_err(Error::Unknown {
                    kind: "option",
                    name: other.to_string(),
                    expected: expected.join(", "),
                }));
            }
        }
    }
    Ok((problem, methods))
}

/// One state from a Python number, sequence or array (n entries). A float
/// (numpy's float64 is one) and a float64 array are read directly; other
/// arrays element by element, never through `float(array)`, which numpy
/// deprecates for arrays of one element.
fn state_of(x: &Bound<'_, PyAny>, out: &mut [f64; MAX_STATES]) -> PyResult<usize> {
    if let Ok(f) = x.cast::<PyFloat>() {
        out[0] = f.value();
        return Ok(1);
    }
    if let Ok(a) = x.cast::<PyUntypedArray>() {
        if a.ndim() > 1 {
            return Err(py_err(Error::invalid(
                "x",
                format!("an array of shape {:?}, expected one state", a.shape()),
            )));
        }
        if a.ndim() == 0 {
            out[0] = x.extract::<f64>()?;
            return Ok(1);
        }
        if let Ok(a) = x.cast::<PyArrayDyn<f64>>() {
            if let Ok(v) = a.to_vec() {
                return copy_state(v.iter().copied(), v.len(), out);
            }
            let r = a.readonly();
            let v = r.as_array();
            return copy_state(v.iter().copied(), v.len(), out);
        }
        let v: Vec<f64> = x.extract()?;
        return copy_state(v.iter().copied(), v.len(), out);
    }
    if let Ok(v) = x.extract::<f64>() {
        out[0] = v;
        return Ok(1);
    }
    let v: Vec<f64> = x.extract()?;
    copy_state(v.iter().copied(), v.len(), out)
}

fn copy_state(
    values: impl Iterator<Item = f64>,
    len: usize,
    out: &mut [f64; MAX_STATES],
) -> PyResult<usize> {
    if len > MAX_STATES {
        return Err(py_err(Error::invalid(
            "x",
            format!("{len} numbers (at most {MAX_STATES} states)"),
        )));
    }
    for (o, v) in out.iter_mut().zip(values) {
        *o = v;
    }
    Ok(len)
}

/// A vector as Python returns it: a float for one entry when `scalar`, else
/// a 1-d array.
fn vector<'py>(py: Python<'py>, v: &[f64], scalar: bool) -> Bound<'py, PyAny> {
    if scalar && v.len() == 1 {
        PyFloat::new(py, v[0]).into_any()
    } else {
        PyArray1::from_slice(py, v).into_any()
    }
}

/// A flat row-major sequence of `width`-wide rows: 1-d when `width` is 1 and
/// `squeeze`, else `(rows, width)`.
fn rows<'py>(py: Python<'py>, data: &[f64], width: usize, squeeze: bool) -> Bound<'py, PyAny> {
    if squeeze && width == 1 {
        return PyArray1::from_slice(py, data).into_any();
    }
    let width = width.max(1);
    let a = Array2::from_shape_vec((data.len() / width, width), data.to_vec())
        .expect("rows of equal width");
    a.into_pyarray(py).into_any()
}

/// A plant: its dynamics, dimensions, names, initial states and noise levels.
#[pyclass(module = "mpclab._mpclab", frozen)]
#[derive(Clone)]
struct Plant {
    inner: mpclab::Plant,
}

#[pymethods]
impl Plant {
    /// A built-in plant by name, or a TOML plant file by path (`--plant`).
    #[staticmethod]
    fn resolve(name_or_path: &str) -> PyResult<Plant> {
        mpclab::Plant::resolve(name_or_path)
            .map(|inner| Plant { inner })
            .map_err(py_err)
    }

    /// A plant of the thesis' form `x+ = f0(x) + u + w` from the expression
    /// `f0` in x. With one noise level (or none: 0.2) and no name it is the
    /// command line's `--f0` plant `custom`; `sigma` may list several levels
    /// (the first is the default), `x0` its initial states (default -1,
    /// -0.8, ..., 1).
    #[staticmethod]
    #[pyo3(signature = (f0, sigma=None, x0=None, name=None))]
    fn from_expr(
        f0: &str,
        sigma: Option<&Bound<'_, PyAny>>,
        x0: Option<Vec<f64>>,
        name: Option<&str>,
    ) -> PyResult<Plant> {
        let levels: Option<Vec<f64>> = match sigma {
            None => None,
            Some(s) if s.is_none() => None,
            Some(s) => Some(match s.extract::<f64>() {
                Ok(v) => vec![v],
                Err(_) => s.extract::<Vec<f64>>()?,
            }),
        };
        let inner = match (&levels, name) {
            (None, None) => mpclab::Plant::inline(f0, None, x0),
            (Some(l), None) if l.len() == 1 => mpclab::Plant::inline(f0, Some(l[0]), x0),
            _ => {
                let levels = levels.unwrap_or_else(|| vec![mpclab::plant::INLINE_SIGMA]);
                let x0 = x0.unwrap_or_else(mpclab::plant::inline_x0);
                let list = |v: &[f64]| {
                    v.iter()
                        .map(|x| format!("{x:?}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                };
                let quote = |t: &str| serde_json::to_string(t).expect("a string encodes");
                let text = format!(
                    "name = {}\nf0 = {}\nsigma = [{}]\nx0 = [{}]\n",
                    quote(name.unwrap_or("custom")),
                    quote(f0),
                    list(&levels),
                    list(&x0)
                );
                mpclab::Plant::from_toml(&text, "the plant of from_expr")
            }
        };
        inner.map(|inner| Plant { inner }).map_err(py_err)
    }

    /// A plant from the text of a plant file.
    #[staticmethod]
    fn from_toml(text: &str) -> PyResult<Plant> {
        mpclab::Plant::from_toml(text, "plant text")
            .map(|inner| Plant { inner })
            .map_err(py_err)
    }

    #[getter]
    fn name(&self) -> String {
        self.inner.name().to_string()
    }

    #[getter]
    fn description(&self) -> String {
        self.inner.description().to_string()
    }

    /// `f0` for the thesis' form, else the expressions joined with `; `.
    #[getter]
    fn formula(&self) -> String {
        self.inner.f0_source().to_string()
    }

    /// The number of states n.
    #[getter]
    fn states(&self) -> usize {
        self.inner.states()
    }

    /// The number of controls m.
    #[getter]
    fn controls(&self) -> usize {
        self.inner.controls()
    }

    #[getter]
    fn state_names(&self) -> Vec<String> {
        self.inner
            .state_names()
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    #[getter]
    fn control_names(&self) -> Vec<String> {
        self.inner
            .control_names()
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    /// Whether the plant has the thesis' form `x+ = f0(x) + u + w`.
    #[getter]
    fn thesis_form(&self) -> bool {
        self.inner.is_scalar_affine()
    }

    /// The initial states: shape (k,) for one state, (k, n) otherwise.
    #[getter]
    fn x0<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let n = self.inner.states();
        let flat: Vec<f64> = self
            .inner
            .x0_grid()
            .iter()
            .flat_map(|x| x.iter().copied())
            .collect();
        rows(py, &flat, n, true)
    }

    /// The noise levels: sigma per level for one state, else each level's
    /// standard deviations per state, shape (levels, n).
    #[getter]
    fn noise_levels<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let n = self.inner.states();
        let flat: Vec<f64> = self
            .inner
            .noise_levels()
            .iter()
            .flat_map(|l| l.std().to_vec())
            .collect();
        rows(py, &flat, n, true)
    }

    /// The default noise: the first level (a float for one state).
    #[getter]
    fn default_sigma<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        vector(py, self.inner.default_noise().std(), true)
    }

    /// The plant's own horizon N (None: the thesis' 5).
    #[getter]
    fn horizon(&self) -> Option<usize> {
        self.inner.defaults().horizon
    }

    /// The closed-loop steps of an episode (the plant's, else 10).
    #[getter]
    fn steps(&self) -> usize {
        mpclab::embed::steps_of(None, &self.inner)
    }

    /// The controls' bounds per control, `(lo, hi)` (±inf for none).
    #[getter]
    fn bounds(&self) -> Vec<(f64, f64)> {
        let b = self.inner.bounds();
        b.lo().iter().copied().zip(b.hi().iter().copied()).collect()
    }

    /// The next state `f(x, u)` without noise.
    fn f<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (mut xs, mut us) = ([0.0; MAX_STATES], [0.0; MAX_STATES]);
        let n = state_of(x, &mut xs)?;
        let m = state_of(u, &mut us)?;
        let plant = &self.inner;
        if n != plant.states() || m != plant.controls() {
            return Err(PyValueError::new_err(format!(
                "plant '{}' has {} states and {} controls, got x of {n} and u of {m}",
                plant.name(),
                plant.states(),
                plant.controls()
            )));
        }
        let mut out = [0.0; MAX_STATES];
        plant.step(&xs[..n], &us[..m], &mut out[..n]);
        Ok(vector(py, &out[..n], true))
    }

    fn __repr__(&self) -> String {
        format!(
            "Plant('{}', states={}, controls={}, {})",
            self.inner.name(),
            self.inner.states(),
            self.inner.controls(),
            self.inner.formula()
        )
    }

    fn __eq__(&self, other: &Plant) -> bool {
        self.inner == other.inner
    }
}

/// What a controller decided at one state: the first control, its value
/// estimate, init's plan and the method's own solution.
#[pyclass(module = "mpclab._mpclab", frozen, get_all)]
struct Decision {
    /// The measured state.
    x: Py<PyAny>,
    /// The first control (a float for one control).
    u: Py<PyAny>,
    /// The controller's estimate of the N-step expected cost, if it has one.
    value: Option<f64>,
    /// init's control sequence U: shape (N,) for one control, (N, m) otherwise.
    plan: Option<Py<PyAny>>,
    /// tree: one control per node (stage order); saa, moments: their own U.
    solution: Option<Py<PyAny>>,
    /// Fallbacks during this call (global minimiser, DP-to-init).
    fallbacks: u64,
    /// Halved continuation steps during this call.
    halved_steps: u64,
}

#[pymethods]
impl Decision {
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let value = self.value.map_or("None".to_string(), |v| format!("{v:?}"));
        Ok(format!(
            "Decision(u={}, value={value}, fallbacks={})",
            self.u.bind(py).repr()?,
            self.fallbacks
        ))
    }
}

impl Decision {
    fn of(py: Python<'_>, r: &ControlReport, m: usize) -> Decision {
        let seq = |s: &Option<Rows>| s.as_ref().map(|r| rows(py, &r.data, m, true).unbind());
        Decision {
            x: vector(py, &r.x.value, r.x.flat).unbind(),
            u: vector(py, &r.u.value, true).unbind(),
            value: r.value,
            plan: seq(&r.u_sequence),
            solution: seq(&r.solution),
            fallbacks: r.fallbacks,
            halved_steps: r.halved_steps,
        }
    }
}

/// A model predictive controller on one problem, built as `mpclab control`
/// builds it.
#[pyclass(module = "mpclab._mpclab", frozen, subclass)]
struct Controller {
    session: Mutex<ControlSession>,
    kind: ControllerKind,
    plant: Plant,
    problem: Problem,
}

impl Controller {
    /// The controller, for this call. A call of `many` on another thread
    /// holds it with the GIL released: waiting for it here with the GIL held
    /// would keep that call from ever taking the GIL back, so the wait
    /// releases the GIL.
    fn session<'a>(&'a self, py: Python<'_>) -> PyResult<MutexGuard<'a, ControlSession>> {
        loop {
            match self.session.try_lock() {
                Ok(guard) => return Ok(guard),
                Err(TryLockError::WouldBlock) => {
                    py.detach(|| std::thread::sleep(Duration::from_micros(50)))
                }
                Err(TryLockError::Poisoned(_)) => {
                    return Err(PyRuntimeError::new_err(
                        "the controller failed in an earlier call",
                    ))
                }
            }
        }
    }
}

#[pymethods]
impl Controller {
    /// `kind` on `plant` with the flags of `flags` (name -> the flag's text).
    #[new]
    #[pyo3(signature = (kind, plant, flags=None))]
    fn new(kind: &str, plant: &Plant, flags: Option<&Bound<'_, PyDict>>) -> PyResult<Controller> {
        let (problem_flags, methods) = flags_of(plant, flags)?;
        let problem = problem_flags.problem(None).map_err(py_err)?;
        let kind = ControllerKind::from_name(kind).map_err(py_err)?;
        let options = methods.options().map_err(py_err)?;
        let session = ControlSession::new(&problem, kind, &options).map_err(py_err)?;
        Ok(Controller {
            session: Mutex::new(session),
            kind,
            plant: Plant {
                inner: problem.plant.clone(),
            },
            problem,
        })
    }

    /// The first control at the state `x`: a float for one control, else an
    /// array of m.
    fn __call__<'py>(&self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let mut buf = [0.0; MAX_STATES];
        let n = state_of(x, &mut buf)?;
        let d = self.session(py)?.decide(&buf[..n]).map_err(py_err)?;
        Ok(vector(py, &d.u, true))
    }

    /// Everything `mpclab control --json` reports at `x`.
    fn decide(&self, py: Python<'_>, x: &Bound<'_, PyAny>) -> PyResult<Decision> {
        let mut buf = [0.0; MAX_STATES];
        let n = state_of(x, &mut buf)?;
        let r = self.session(py)?.report(&buf[..n]).map_err(py_err)?;
        Ok(Decision::of(py, &r, self.problem.controls()))
    }

    /// The first controls at many states: `xs` of shape (k,) for one state
    /// or (k, n), float64, C-contiguous; returns (k,) for one control, else
    /// (k, m). The GIL is released in blocks, Ctrl-C checked between them.
    fn _many<'py>(
        &self,
        py: Python<'py>,
        xs: PyReadonlyArrayDyn<'py, f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.problem.states();
        let m = self.problem.controls();
        let shape = xs.shape().to_vec();
        let ok = match shape.as_slice() {
            [_] => n == 1,
            [_, w] => *w == n,
            _ => false,
        };
        if !ok {
            return Err(py_err(Error::invalid(
                "xs",
                format!(
                    "an array of shape {shape:?}, but plant '{}' has {n} state{}: expected {}",
                    self.problem.plant.name(),
                    if n == 1 { "" } else { "s" },
                    if n == 1 {
                        "(k,) or (k, 1)".to_string()
                    } else {
                        format!("(k, {n})")
                    }
                ),
            )));
        }
        let data = xs.as_slice()?;
        let k = data.len() / n.max(1);
        let mut out = vec![0.0; k * m];
        const BLOCK: usize = 2048;
        let mut guard = self.session(py)?;
        let session: &mut ControlSession = &mut guard;
        for (start, chunk) in out
            .chunks_mut(BLOCK * m)
            .enumerate()
            .map(|(i, c)| (i * BLOCK, c))
        {
            let done: Result<(), Error> = py.detach(|| {
                for (j, u) in chunk.chunks_exact_mut(m).enumerate() {
                    let i = start + j;
                    let d = session.decide(&data[i * n..(i + 1) * n])?;
                    u.copy_from_slice(&d.u);
                }
                Ok(())
            });
            done.map_err(py_err)?;
            py.check_signals()?;
        }
        drop(guard);
        Ok(if m == 1 {
            out.into_pyarray(py).into_any()
        } else {
            Array2::from_shape_vec((k, m), out)
                .expect("k rows of m")
                .into_pyarray(py)
                .into_any()
        })
    }

    /// The closed loop from `x0` on the noise `noise` (flat, n per step):
    /// (states (T+1)*n, controls T*m, stage costs T, step times T, cost).
    #[allow(clippy::type_complexity)]
    fn _closed_loop(
        &self,
        py: Python<'_>,
        x0: Vec<f64>,
        noise: PyReadonlyArrayDyn<'_, f64>,
    ) -> PyResult<(Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>, f64)> {
        let n = self.problem.states();
        let noise = noise.as_slice()?;
        if noise.len() % n != 0 {
            return Err(py_err(Error::invalid(
                "noise",
                format!(
                    "{} numbers, not a whole number of steps of {n}",
                    noise.len()
                ),
            )));
        }
        let mut session = self.session(py)?;
        let t = mpclab::sim::closed_loop(session.controller_mut(), &x0, noise).map_err(py_err)?;
        let flat = |v: &[mpclab::vector::State]| v.iter().flat_map(|x| x.iter().copied()).collect();
        let u: Vec<f64> = t.u.iter().flat_map(|u| u.iter().copied()).collect();
        Ok((flat(&t.x), u, t.stage_cost, t.step_time, t.cost))
    }

    /// Seconds per call of the library's own decision at `x` (the same
    /// checked call as `ctl(x)`), timed in Rust over `calls` calls with the
    /// GIL released: what `ctl(x)` costs beyond it is the binding's overhead.
    fn _time_decide(&self, py: Python<'_>, x: &Bound<'_, PyAny>, calls: usize) -> PyResult<f64> {
        let mut buf = [0.0; MAX_STATES];
        let n = state_of(x, &mut buf)?;
        let mut guard = self.session(py)?;
        let session: &mut ControlSession = &mut guard;
        let x = &buf[..n];
        let seconds: Result<f64, Error> = py.detach(|| {
            let t0 = std::time::Instant::now();
            for _ in 0..calls {
                std::hint::black_box(session.decide(std::hint::black_box(x))?);
            }
            Ok(t0.elapsed().as_secs_f64() / calls.max(1) as f64)
        });
        seconds.map_err(py_err)
    }

    /// The controller's name.
    #[getter]
    fn name(&self) -> &'static str {
        self.kind.name()
    }

    #[getter]
    fn plant(&self) -> Plant {
        self.plant.clone()
    }

    /// The horizon N.
    #[getter]
    fn horizon(&self) -> usize {
        self.problem.horizon
    }

    /// The noise standard deviations per state (a float for one state).
    #[getter]
    fn sigma<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        vector(py, self.problem.noise.std(), true)
    }

    /// The noise covariance, shape (n, n).
    #[getter]
    fn noise_cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        rows(py, self.problem.noise.cov(), self.problem.states(), false)
    }

    #[getter]
    fn states(&self) -> usize {
        self.problem.states()
    }

    #[getter]
    fn controls(&self) -> usize {
        self.problem.controls()
    }

    /// The thesis' cost's a and c, where the cost has that form.
    #[getter]
    fn a(&self) -> Option<f64> {
        self.problem
            .cost
            .is_scalar_thesis()
            .then(|| self.problem.cost.a())
    }

    #[getter]
    fn c(&self) -> Option<f64> {
        self.problem
            .cost
            .is_scalar_thesis()
            .then(|| self.problem.cost.c())
    }

    fn __repr__(&self) -> PyResult<String> {
        Ok(format!(
            "Controller('{}', plant='{}', sigma={}, N={})",
            self.kind.name(),
            self.problem.plant.name(),
            self.problem.noise.label(),
            self.problem.horizon
        ))
    }
}

/// `mpclab bench`'s report as its JSON text: the Monte-Carlo case run on a
/// thread with the GIL released, Ctrl-C (checked every 20 ms) stopping the
/// workers between runs and raising `KeyboardInterrupt`.
#[pyfunction]
#[pyo3(signature = (plant, flags, x0, runs, steps, seed, controllers, threads, dp202_runs, modern_runs))]
#[allow(clippy::too_many_arguments)]
fn _bench(
    py: Python<'_>,
    plant: &Plant,
    flags: Option<&Bound<'_, PyDict>>,
    x0: Option<String>,
    runs: usize,
    steps: Option<usize>,
    seed: u64,
    controllers: String,
    threads: Option<usize>,
    dp202_runs: Option<usize>,
    modern_runs: Option<usize>,
) -> PyResult<String> {
    let (problem, methods) = flags_of(plant, flags)?;
    let bench = BenchFlags {
        x0,
        runs,
        steps,
        seed,
        controllers,
        threads,
        dp202_runs,
        modern_runs,
    };
    let config = bench.config(&problem, &methods).map_err(py_err)?;
    let cancel = AtomicBool::new(false);
    let mut interrupted: Option<PyErr> = None;
    let result = py.detach(|| {
        std::thread::scope(|s| {
            let job = s.spawn(|| {
                mpclab::bench::run_case_cancellable(
                    &config,
                    &mut mpclab::sink::NullSink,
                    &mut |_, _| {},
                    &cancel,
                )
            });
            while !job.is_finished() {
                std::thread::sleep(Duration::from_millis(20));
                if interrupted.is_none() {
                    if let Err(e) = Python::attach(|py| py.check_signals()) {
                        cancel.store(true, Ordering::Relaxed);
                        interrupted = Some(e);
                    }
                }
            }
            job.join()
        })
    });
    if let Some(e) = interrupted {
        return Err(e);
    }
    let (report, _) = result
        .map_err(|_| PyRuntimeError::new_err("the Monte-Carlo run panicked"))?
        .map_err(py_err)?;
    report.to_json().map_err(py_err)
}

/// The common random numbers of `mpclab bench`: the noise `w_0..w_{T-1}`
/// (flat, n per step) of run `run` from initial state `x0_index`, for the
/// problem's plant and noise.
#[pyfunction]
#[pyo3(signature = (plant, flags, seed, x0_index, run, steps))]
fn _noise<'py>(
    py: Python<'py>,
    plant: &Plant,
    flags: Option<&Bound<'py, PyDict>>,
    seed: u64,
    x0_index: usize,
    run: u64,
    steps: usize,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (problem_flags, _) = flags_of(plant, flags)?;
    let problem = problem_flags.problem(None).map_err(py_err)?;
    let mut out = vec![0.0; steps * problem.states()];
    mpclab::sim::noise::fill(
        seed,
        &problem.plant,
        &problem.noise,
        x0_index,
        run,
        &mut out,
    );
    Ok(PyArray1::from_vec(py, out))
}

/// The plant side of a Gymnasium-style environment: one problem, the state,
/// and each step's stage cost and successor as the closed loop computes them.
#[pyclass(module = "mpclab._mpclab")]
struct EnvCore {
    problem: Problem,
    x: Vec<f64>,
    k: usize,
    total: f64,
}

#[pymethods]
impl EnvCore {
    #[new]
    #[pyo3(signature = (plant, flags=None))]
    fn new(plant: &Plant, flags: Option<&Bound<'_, PyDict>>) -> PyResult<EnvCore> {
        let (problem_flags, _) = flags_of(plant, flags)?;
        let problem = problem_flags.problem(None).map_err(py_err)?;
        let n = problem.states();
        Ok(EnvCore {
            problem,
            x: vec![0.0; n],
            k: 0,
            total: 0.0,
        })
    }

    /// Starts an episode at `x0` (n finite numbers).
    fn reset(&mut self, x0: Vec<f64>) -> PyResult<()> {
        let n = self.problem.states();
        if x0.len() != n {
            return Err(py_err(Error::invalid(
                "x0",
                format!(
                    "{} entries, but plant '{}' has {n} states ({})",
                    x0.len(),
                    self.problem.plant.name(),
                    self.problem.plant.state_names().join(", ")
                ),
            )));
        }
        if let Some(v) = x0.iter().find(|v| !v.is_finite()) {
            return Err(py_err(Error::invalid(
                "x0",
                format!("{v} (must be finite)"),
            )));
        }
        self.x = x0;
        self.k = 0;
        self.total = 0.0;
        Ok(())
    }

    /// Applies `u` with the noise `w`: returns (stage cost, the run's cost so
    /// far), the state moved to `f(x, u) + w`.
    fn step(&mut self, u: Vec<f64>, w: Vec<f64>) -> PyResult<(f64, f64)> {
        let (n, m) = (self.problem.states(), self.problem.controls());
        if u.len() != m || w.len() != n {
            return Err(py_err(Error::invalid(
                "u",
                format!(
                    "{} numbers, but plant '{}' has {m} control{} ({})",
                    u.len(),
                    self.problem.plant.name(),
                    if m == 1 { "" } else { "s" },
                    self.problem.plant.control_names().join(", ")
                ),
            )));
        }
        if let Some(v) = u.iter().find(|v| !v.is_finite()) {
            return Err(py_err(Error::invalid("u", format!("{v} (must be finite)"))));
        }
        let (g, next) = mpclab::sim::transition(&self.problem, &self.x, &u, &w);
        if !(g.is_finite() && next.is_finite()) {
            return Err(py_err(Error::non_finite(
                &self.problem,
                "env",
                format!("f(x, u) + w became non-finite at step {}", self.k),
                &self.x,
            )));
        }
        self.x = next.iter().copied().collect();
        self.k += 1;
        self.total += g;
        Ok((g, self.total))
    }

    /// The terminal cost at the current state.
    fn terminal_cost(&self) -> f64 {
        mpclab::sim::terminal_cost(&self.problem, &self.x)
    }

    #[getter]
    fn x(&self) -> Vec<f64> {
        self.x.clone()
    }

    #[getter]
    fn k(&self) -> usize {
        self.k
    }

    /// The controls' bounds per control, `(lo, hi)`.
    #[getter]
    fn bounds(&self) -> Vec<(f64, f64)> {
        let b = &self.problem.bounds;
        b.lo().iter().copied().zip(b.hi().iter().copied()).collect()
    }

    #[getter]
    fn states(&self) -> usize {
        self.problem.states()
    }

    #[getter]
    fn controls(&self) -> usize {
        self.problem.controls()
    }
}

/// The names of the controllers, in report order.
#[pyfunction]
fn controller_names() -> Vec<&'static str> {
    ControllerKind::ALL.iter().map(|k| k.name()).collect()
}

/// The names of the built-in plants.
#[pyfunction]
fn plant_names() -> Vec<String> {
    mpclab::Plant::builtins()
        .iter()
        .map(|p| p.name().to_string())
        .collect()
}

/// The controller options' names (keyword arguments of `controller`).
#[pyfunction]
fn option_names() -> (Vec<&'static str>, Vec<&'static str>) {
    (PROBLEM_FLAGS.to_vec(), METHOD_FLAGS.to_vec())
}

#[pymodule]
fn _mpclab(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Plant>()?;
    m.add_class::<Controller>()?;
    m.add_class::<Decision>()?;
    m.add_class::<EnvCore>()?;
    m.add_function(wrap_pyfunction!(_bench, m)?)?;
    m.add_function(wrap_pyfunction!(_noise, m)?)?;
    m.add_function(wrap_pyfunction!(controller_names, m)?)?;
    m.add_function(wrap_pyfunction!(plant_names, m)?)?;
    m.add_function(wrap_pyfunction!(option_names, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
