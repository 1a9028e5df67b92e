//! The Rerun sink: recordings decoded with the rerun crate's own reader and
//! checked entity by entity (paths, timelines, row counts and values against
//! what the sink was given, the blueprint, and what `rerun rrd verify`
//! checks), streaming to an in-process gRPC server of the SDK's protocol,
//! and the failure cases (no viewer, refused connect, viewer gone
//! mid-stream, unwritable or unfinished save).
//!
//! Everything runs inside `cargo test`: no `rerun` command-line tool, no
//! Python.
#![cfg(feature = "rerun")]

use mpclab::vector::{scalars, Control, State};
use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufReader, Read as _, Seek as _, SeekFrom};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mpclab::controller::{ControllerKind, StageView};
use mpclab::palette::rgb;
use mpclab::problem::{Plant, Problem};
use mpclab::rerun_sink::{self, RerunTarget};
use mpclab::sim::montecarlo::{self, McConfig, McResult};
use mpclab::sink::{McSummary, Sink, StepEvent};

use rerun::external::arrow::array::{Array as _, ArrayRef, AsArray as _};
use rerun::external::re_log_encoding::{
    ApplicationIdInjector, CachingApplicationIdInjector, Decodable as _, DecoderApp,
    RawRrdManifest, ToApplication as _,
};
use rerun::external::re_log_types::{BlueprintActivationCommand, StoreId, StoreKind};
use rerun::external::re_sdk_types::reflection::{
    generate_reflection, ComponentDescriptorExt as _, Reflection,
};
use rerun::log::{Chunk, ChunkId, LogMsg, RowId};
use rerun::Loggable as _;

use re_protos::log_msg::v1alpha1::{ArrowMsg as ArrowMsgProto, LogMsg as LogMsgProto};
use re_protos::sdk_comms::v1alpha1::message_proxy_service_server::{
    MessageProxyService, MessageProxyServiceServer,
};
use re_protos::sdk_comms::v1alpha1::{
    ReadMessagesRequest, ReadMessagesResponse, ReadTablesRequest, ReadTablesResponse,
    WriteMessagesRequest, WriteMessagesResponse, WriteTableRequest, WriteTableResponse,
};

// ---------------------------------------------------------------------------
// A decoded recording

/// The timeline the SDK stamps every row with; the sink's are the others.
const SDK_TIMELINE: &str = "log_time";

/// One logged row of an entity.
#[derive(Clone, Debug)]
struct Row {
    row_id: RowId,
    /// The row's time on each of the sink's timelines; empty for static data.
    times: BTreeMap<String, i64>,
    /// The row's cell of each component it has, by component identifier
    /// (e.g. `Scalars:scalars`).
    cells: BTreeMap<String, ArrayRef>,
}

impl Row {
    fn is_static(&self) -> bool {
        self.times.is_empty()
    }

    fn time(&self, timeline: &str) -> i64 {
        *self
            .times
            .get(timeline)
            .unwrap_or_else(|| panic!("row without time on `{timeline}`: {:?}", self.times))
    }

    fn timelines(&self) -> BTreeSet<&str> {
        self.times.keys().map(String::as_str).collect()
    }

    fn cell(&self, component: &str) -> &ArrayRef {
        self.cells.get(component).unwrap_or_else(|| {
            panic!(
                "row without `{component}`; it has {:?}",
                self.cells.keys().collect::<Vec<_>>()
            )
        })
    }

    fn scalars(&self) -> Vec<f64> {
        rerun::components::Scalar::from_arrow(self.cell("Scalars:scalars"))
            .expect("Scalars")
            .into_iter()
            .map(|s| s.0 .0)
            .collect()
    }

    /// The one value of a `Scalars` row.
    fn scalar(&self) -> f64 {
        let v = self.scalars();
        assert_eq!(v.len(), 1, "{v:?}");
        v[0]
    }

    fn positions(&self) -> Vec<[f32; 2]> {
        rerun::components::Position2D::from_arrow(self.cell("Points2D:positions"))
            .expect("Points2D")
            .into_iter()
            .map(|p| p.0 .0)
            .collect()
    }

    fn strips(&self) -> Vec<Vec<[f32; 2]>> {
        rerun::components::LineStrip2D::from_arrow(self.cell("LineStrips2D:strips"))
            .expect("LineStrips2D")
            .into_iter()
            .map(|s| s.0.into_iter().map(|p| p.0).collect())
            .collect()
    }

    /// A component of UTF-8 strings (names, texts, view origins, ...).
    fn strings(&self, component: &str) -> Vec<String> {
        let cell = self.cell(component);
        let strings = cell
            .as_string_opt::<i32>()
            .unwrap_or_else(|| panic!("`{component}` is {}, not UTF-8", cell.data_type()));
        strings
            .iter()
            .map(|s| s.unwrap_or("").to_string())
            .collect()
    }

    fn string(&self, component: &str) -> String {
        let v = self.strings(component);
        assert_eq!(v.len(), 1, "`{component}`: {v:?}");
        v.into_iter().next().unwrap()
    }

    fn colors(&self, component: &str) -> Vec<rerun::Color> {
        rerun::components::Color::from_arrow(self.cell(component)).expect("Color")
    }
}

/// Everything in a recording, decoded: entity path → rows in logging order,
/// for the data and for the blueprint.
#[derive(Debug, Default)]
struct Recording {
    data: BTreeMap<String, Vec<Row>>,
    blueprint: BTreeMap<String, Vec<Row>>,
    activations: Vec<BlueprintActivationCommand>,
    /// The stores announced (`SetStoreInfo`).
    stores: BTreeSet<StoreId>,
    /// The chunk ids of every store, to hold against the file's footer.
    chunks: BTreeMap<StoreId, BTreeSet<ChunkId>>,
    /// What `rerun rrd verify` would report.
    errors: Vec<String>,
}

impl Recording {
    /// Decodes an `.rrd` file with the SDK's decoder, and checks its footer
    /// as `rerun rrd verify` does: one manifest per store, listing exactly
    /// the store's chunks, each at the byte range it gives.
    fn read(path: &Path) -> Recording {
        let file = std::fs::File::open(path).expect("open the recording");
        let mut decoder = DecoderApp::decode_lazy(BufReader::new(file));
        let messages: Vec<LogMsg> = decoder
            .by_ref()
            .map(|m| m.expect("a decodable message"))
            .collect();
        let manifests = decoder.rrd_manifests().expect("readable RRD manifests");
        let mut rec = Recording::from_messages(messages);
        rec.check_manifests(path, &manifests);
        rec
    }

    fn from_messages(messages: impl IntoIterator<Item = LogMsg>) -> Recording {
        let reflection = generate_reflection().expect("rerun's type reflection");
        let mut rec = Recording::default();
        for msg in messages {
            match msg {
                LogMsg::SetStoreInfo(info) => {
                    rec.stores.insert(info.info.store_id.clone());
                }
                LogMsg::BlueprintActivationCommand(cmd) => rec.activations.push(cmd),
                LogMsg::ArrowMsg(store_id, arrow) => {
                    let chunk = match Chunk::from_arrow_msg(&arrow) {
                        Ok(c) => c,
                        Err(e) => {
                            rec.errors.push(format!("undecodable chunk: {e}"));
                            continue;
                        }
                    };
                    if let Err(e) = chunk.sanity_check() {
                        rec.errors.push(format!("{}: {e}", chunk.entity_path()));
                    }
                    verify_components(&reflection, &chunk, &mut rec.errors);
                    rec.chunks
                        .entry(store_id.clone())
                        .or_default()
                        .insert(chunk.id());
                    let entities = match store_id.kind() {
                        StoreKind::Recording => &mut rec.data,
                        StoreKind::Blueprint => &mut rec.blueprint,
                    };
                    let rows = entities.entry(chunk.entity_path().to_string()).or_default();
                    rows.extend(chunk_rows(&chunk));
                }
            }
        }
        for rows in rec.data.values_mut().chain(rec.blueprint.values_mut()) {
            rows.sort_by_key(|r| r.row_id);
        }
        rec
    }

    fn check_manifests(&mut self, path: &Path, manifests: &[RawRrdManifest]) {
        let mut file = std::fs::File::open(path).expect("open the recording");
        let mut listed: BTreeMap<StoreId, BTreeSet<ChunkId>> = BTreeMap::new();
        for m in manifests {
            let ids: Vec<ChunkId> = m.col_chunk_id().expect("chunk ids").collect();
            let offsets: Vec<u64> = m.col_chunk_byte_offset().expect("offsets").collect();
            let sizes: Vec<u64> = m.col_chunk_byte_size().expect("sizes").collect();
            assert_eq!((ids.len(), offsets.len()), (sizes.len(), sizes.len()));
            for ((&id, &offset), &size) in ids.iter().zip(&offsets).zip(&sizes) {
                let mut buf = vec![0; size as usize];
                file.seek(SeekFrom::Start(offset)).expect("seek");
                file.read_exact(&mut buf).expect("read a chunk");
                let at_offset = ArrowMsgProto::from_rrd_bytes(&buf)
                    .and_then(|msg| msg.to_application(()))
                    .map_err(|e| e.to_string())
                    .and_then(|msg| Chunk::from_arrow_msg(&msg).map_err(|e| e.to_string()));
                match at_offset {
                    Ok(chunk) if chunk.id() == id => {}
                    Ok(chunk) => self.errors.push(format!(
                        "manifest: chunk {id} at byte {offset} is {}",
                        chunk.id()
                    )),
                    Err(e) => self
                        .errors
                        .push(format!("manifest: no chunk at byte {offset}: {e}")),
                }
            }
            if listed
                .insert(m.store_id.clone(), ids.into_iter().collect())
                .is_some()
            {
                self.errors
                    .push(format!("more than one manifest for {:?}", m.store_id));
            }
        }
        if listed != self.chunks {
            self.errors.push(format!(
                "the footer lists the chunks {listed:?}, the file has {:?}",
                self.chunks
            ));
        }
    }

    /// The recording decodes and verifies without an error, is one
    /// recording of `app_id` named after it, and has one blueprint,
    /// activated, whose layout is the sink's: the views below, the time
    /// panel on `tick`.
    fn assert_sound(&self, app_id: &str) {
        self.assert_sound_with(app_id, &[]);
    }

    /// [`Recording::assert_sound`] with `extra` views (class, name, origin)
    /// beside the thesis' ones.
    fn assert_sound_with(&self, app_id: &str, extra: &[(&str, &str, &str)]) {
        assert!(self.errors.is_empty(), "{:#?}", self.errors);
        let kinds: BTreeSet<(StoreKind, String)> = self
            .stores
            .iter()
            .map(|id| (id.kind(), id.application_id().to_string()))
            .collect();
        assert_eq!(
            kinds,
            BTreeSet::from([
                (StoreKind::Recording, app_id.to_string()),
                (StoreKind::Blueprint, app_id.to_string())
            ]),
            "one recording and one blueprint of the application"
        );
        assert_eq!(self.activations.len(), 1, "{:?}", self.activations);
        let activation = &self.activations[0];
        assert!(activation.make_active, "{activation:?}");
        assert!(activation.blueprint_id.is_blueprint());
        assert!(
            self.stores.contains(&activation.blueprint_id),
            "the activated blueprint is the one sent"
        );
        let name = self
            .static_row("/__properties", "RecordingInfo:name")
            .string("RecordingInfo:name");
        assert_eq!(name, app_id, "the recording is named after the application");

        for path in ["/viewport", "/time_panel"] {
            assert!(
                self.blueprint.contains_key(path),
                "no {path} in the blueprint"
            );
        }
        let timeline = self.blueprint["/time_panel"]
            .iter()
            .find(|r| r.cells.contains_key("TimePanelBlueprint:timeline"))
            .expect("the time panel names a timeline")
            .string("TimePanelBlueprint:timeline");
        assert_eq!(timeline, "tick");
        let views: BTreeSet<(String, String, String)> = self
            .blueprint
            .values()
            .flatten()
            .filter(|r| r.cells.contains_key("ViewBlueprint:space_origin"))
            .map(|r| {
                (
                    r.string("ViewBlueprint:class_identifier"),
                    r.string("ViewBlueprint:display_name"),
                    r.string("ViewBlueprint:space_origin"),
                )
            })
            .collect();
        let expected: BTreeSet<(String, String, String)> = [
            ("TimeSeries", "state x", "/state"),
            ("TimeSeries", "control u", "/control"),
            ("TimeSeries", "stage cost g(x, u)", "/stage_cost"),
            ("TimeSeries", "controller time (µs)", "/step_time_us"),
            ("2D", "value functions J_k(x)", "/value_function"),
            (
                "2D",
                "Monte-Carlo mean cost over x0 (± 1 se)",
                "/montecarlo",
            ),
            ("TimeSeries", "episode cost", "/episode_cost"),
            ("TextDocument", "problem", "/problem"),
        ]
        .into_iter()
        .chain(extra.iter().copied())
        .map(|(c, n, o)| (c.to_string(), n.to_string(), o.to_string()))
        .collect();
        assert_eq!(views, expected);
    }

    /// The entity paths of the data, the SDK's own (`/__properties`) left out.
    fn paths(&self) -> BTreeSet<&str> {
        self.data
            .keys()
            .map(String::as_str)
            .filter(|p| !p.starts_with("/__"))
            .collect()
    }

    fn rows(&self, path: &str) -> &[Row] {
        self.data
            .get(path)
            .unwrap_or_else(|| panic!("{path} is not in the recording; it has {:?}", self.paths()))
    }

    /// The rows of `path` that carry `component`.
    fn rows_with(&self, path: &str, component: &str) -> Vec<&Row> {
        self.rows(path)
            .iter()
            .filter(|r| r.cells.contains_key(component))
            .collect()
    }

    /// The one static row of `path` with `component`.
    fn static_row(&self, path: &str, component: &str) -> &Row {
        let rows: Vec<&Row> = self
            .rows_with(path, component)
            .into_iter()
            .filter(|r| r.is_static())
            .collect();
        assert_eq!(rows.len(), 1, "{path}: static {component} rows: {rows:?}");
        rows[0]
    }

    /// The temporal `Scalars` rows of `path`, in logging order.
    fn scalar_rows(&self, path: &str) -> Vec<&Row> {
        let rows = self.rows_with(path, "Scalars:scalars");
        assert!(
            rows.iter().all(|r| !r.is_static()),
            "{path}: static scalars"
        );
        rows
    }

    /// Every timeline the sink's rows are on.
    fn timelines(&self) -> BTreeSet<&str> {
        self.data
            .values()
            .flatten()
            .flat_map(Row::timelines)
            .collect()
    }
}

/// The rows of a chunk; a null cell means the row lacks that component.
fn chunk_rows(chunk: &Chunk) -> Vec<Row> {
    (0..chunk.num_rows())
        .zip(chunk.row_ids())
        .map(|(i, row_id)| {
            let times = chunk
                .timelines()
                .iter()
                .filter(|(name, _)| name.as_str() != SDK_TIMELINE)
                .map(|(name, column)| (name.to_string(), column.times_raw()[i]))
                .collect();
            let cells = chunk
                .components()
                .iter()
                .filter(|(_, column)| column.list_array.is_valid(i))
                .map(|(id, column)| (id.to_string(), column.list_array.value(i)))
                .collect();
            Row {
                row_id,
                times,
                cells,
            }
        })
        .collect()
}

/// The checks `rerun rrd verify` makes on every component column: a known,
/// current Rerun component type whose cells all deserialize, in a field of a
/// known, current archetype that has that field with that type.
fn verify_components(reflection: &Reflection, chunk: &Chunk, errors: &mut Vec<String>) {
    for column in chunk.components().values() {
        let desc = &column.descriptor;
        let mut fail =
            |why: String| errors.push(format!("{} {}: {why}", chunk.entity_path(), desc));
        let Some(component_type) = desc.component_type else {
            continue;
        };
        if !component_type.full_name().starts_with("rerun.") {
            continue;
        }
        if desc.component.as_str().ends_with("Indicator") {
            fail("indicator components are deprecated".into());
            continue;
        }
        let Some(reflected) = reflection.components.get(&component_type) else {
            fail("unknown component type".into());
            continue;
        };
        if let Some(note) = reflected.deprecation_summary {
            fail(format!("deprecated component: {note}"));
        }
        for i in 0..column.list_array.len() {
            if let Err(e) = (reflected.verify_arrow_array)(column.list_array.value(i).as_ref()) {
                fail(format!("row {i} does not deserialize: {e}"));
            }
        }
        let Some(archetype) = desc.archetype else {
            continue;
        };
        if !archetype.full_name().starts_with("rerun.") {
            continue;
        }
        let Some(arch) = reflection.archetypes.get(&archetype) else {
            fail("unknown archetype".into());
            continue;
        };
        if let Some(note) = arch.deprecation_summary {
            fail(format!("deprecated archetype: {note}"));
        }
        match arch.field_by_name(desc.archetype_field_name()) {
            None => fail("the archetype has no such field".into()),
            Some(field) if field.component_type != component_type => fail(format!(
                "the field has type {:?} in this version",
                field.component_type
            )),
            Some(_) => {}
        }
    }
}

// ---------------------------------------------------------------------------
// What the sink is given

/// Stages reported for one controller call, and the x0 of the step they
/// belong to: the benchmark reports a call's stages before its steps, so
/// that is the controller's next step.
#[derive(Clone, Debug)]
struct GivenStages {
    controller: ControllerKind,
    episode: u64,
    step: usize,
    x0_index: Option<usize>,
    stages: Vec<StageView>,
}

#[derive(Clone, Debug)]
struct GivenSummary {
    controller: ControllerKind,
    x0: Vec<f64>,
    mean: Vec<f64>,
    stderr: Vec<f64>,
}

/// Every event a sink was given, in order.
#[derive(Debug, Default)]
struct Given {
    steps: Vec<StepEvent>,
    stages: Vec<GivenStages>,
    episode_ends: Vec<(ControllerKind, u64, f64)>,
    summaries: Vec<GivenSummary>,
}

impl Given {
    fn steps_of(&self, kind: ControllerKind, x0_index: usize) -> Vec<&StepEvent> {
        self.steps
            .iter()
            .filter(|e| e.controller == kind && e.x0_index == x0_index)
            .collect()
    }
}

/// Hands every event on to the sink under test and keeps a copy.
struct Tee<'a> {
    inner: &'a mut dyn Sink,
    given: Given,
}

impl Sink for Tee<'_> {
    fn on_problem(&mut self, problem: &Problem) {
        self.inner.on_problem(problem);
    }

    fn on_step(&mut self, ev: &StepEvent) {
        for s in &mut self.given.stages {
            if s.controller == ev.controller && s.x0_index.is_none() {
                s.x0_index = Some(ev.x0_index);
            }
        }
        self.given.steps.push(*ev);
        self.inner.on_step(ev);
    }

    fn on_stages(
        &mut self,
        controller: ControllerKind,
        episode: u64,
        step: usize,
        st: &[StageView],
    ) {
        self.given.stages.push(GivenStages {
            controller,
            episode,
            step,
            x0_index: None,
            stages: st.to_vec(),
        });
        self.inner.on_stages(controller, episode, step, st);
    }

    fn on_episode_end(&mut self, controller: ControllerKind, episode: u64, cost: f64) {
        self.given.episode_ends.push((controller, episode, cost));
        self.inner.on_episode_end(controller, episode, cost);
    }

    fn on_summary(&mut self, s: &McSummary<'_>) {
        self.given.summaries.push(GivenSummary {
            controller: s.controller,
            x0: s.x0.iter().map(|x| x.first()).collect(),
            mean: s.mean_cost.to_vec(),
            stderr: s.stderr.to_vec(),
        });
        self.inner.on_summary(s);
    }

    fn finish(&mut self) {
        self.inner.finish();
    }
}

/// A benchmark recorded through a sink, and what the sink was given.
struct Bench {
    config: McConfig,
    result: McResult,
    given: Given,
}

/// A small Monte-Carlo case recorded through `sink` by the real collector.
fn run_bench(sink: &mut dyn Sink) -> Bench {
    let config = McConfig {
        problem: Problem::thesis(Plant::sine(), 0.3).expect("problem"),
        x0: scalars(&[-1.0, 0.5, 2.0]),
        runs: 2,
        steps: 4,
        seed: 7,
        controllers: vec![ControllerKind::Init, ControllerKind::Spline],
        threads: 1,
        limited_runs: Vec::new(),
        record_runs: 1,
        controller_options: Default::default(),
    };
    let mut tee = Tee {
        inner: sink,
        given: Given::default(),
    };
    let result = montecarlo::run(&config, &mut tee, &mut |_, _| {}).expect("monte carlo");
    Bench {
        config,
        result,
        given: tee.given,
    }
}

/// What a step series plots of a step.
type Quantity = fn(&StepEvent) -> f64;

/// The step-level quantities, each logged on `/<quantity>/<name>/x0_<i>`,
/// and how the sink derives each from a step.
const QUANTITIES: [(&str, Quantity); 4] = [
    ("state", |e| e.x.first()),
    ("control", |e| e.u.first()),
    ("stage_cost", |e| e.stage_cost),
    ("step_time_us", |e| e.seconds * 1e6),
];

/// `/<root>/<name>` of every controller: they carry the static y flip.
fn flipped_roots() -> Vec<String> {
    ControllerKind::ALL
        .iter()
        .flat_map(|k| ["/value_function", "/montecarlo"].map(|r| format!("{r}/{}", k.name())))
        .collect()
}

fn assert_y_flipped(rec: &Recording) {
    for path in flipped_roots() {
        let row = rec.static_row(&path, "Transform3D:scale");
        let scale =
            rerun::components::Scale3D::from_arrow(row.cell("Transform3D:scale")).expect("Scale3D");
        assert_eq!(scale.len(), 1);
        assert_eq!(scale[0].0 .0, [1.0, -1.0, 1.0], "{path}");
    }
}

/// The series of `/<quantity>/<name>/x0_<i>` are styled once, statically,
/// in the controller's colour and named after the series.
fn assert_series_style(rec: &Recording, path: &str, kind: ControllerKind, name: &str) {
    let style = rec.static_row(path, "SeriesLines:names");
    assert_eq!(style.strings("SeriesLines:names"), [name], "{path}");
    let (r, g, b) = rgb(kind);
    assert_eq!(
        style.colors("SeriesLines:colors"),
        [rerun::Color::from_rgb(r, g, b)],
        "{path}"
    );
}

fn assert_problem(rec: &Recording, problem: &Problem) {
    let text = rec
        .static_row("/problem", "TextDocument:text")
        .string("TextDocument:text");
    for line in [
        format!("| plant | {} |", problem.plant.name()),
        format!("| f0(x) | `{}` |", problem.plant.f0_source()),
        format!("| sigma | {} |", problem.sigma()),
        format!("| horizon N | {} |", problem.horizon),
    ] {
        assert!(text.contains(&line), "{line:?} not in {text:?}");
    }
}

/// Everything a recorded benchmark must hold, derived from its
/// configuration, its report and what the sink was given.
fn assert_bench_recording(rec: &Recording, bench: &Bench, app_id: &str) {
    let Bench {
        config,
        result,
        given,
    } = bench;
    rec.assert_sound(app_id);
    let nx = config.x0.len();
    // Run 0 only: one episode, so a step's tick is its step.
    assert_eq!(config.record_runs, 1);
    let recorded_runs = config.record_runs;

    // A few paths by name, and the timelines.
    for path in [
        "/problem",
        "/state/init/x0_0",
        "/state/spline/x0_2",
        "/control/spline/x0_1",
        "/stage_cost/init/x0_2",
        "/step_time_us/spline/x0_0",
        "/episode_cost/spline",
        "/value_function/spline/x0_0/stage_1/spline",
        "/value_function/spline/x0_2/stage_1/grid",
        "/montecarlo/init/mean_cost",
        "/montecarlo/spline/stderr_band",
        "/montecarlo/spline/error_bars",
    ] {
        assert!(
            rec.paths().contains(path),
            "{path} not in {:?}",
            rec.paths()
        );
    }
    assert_eq!(
        rec.timelines(),
        BTreeSet::from(["episode", "step", "tick", "x0_index"])
    );

    // Exactly these entities: per controller its series, episode costs and
    // Monte-Carlo curves; per reported stage its three value-function
    // entities; the y flips; the problem.
    let mut expected: BTreeSet<String> = flipped_roots().into_iter().collect();
    expected.insert("/problem".into());
    for kind in &config.controllers {
        let name = kind.name();
        for i in 0..nx {
            for (q, _) in QUANTITIES {
                expected.insert(format!("/{q}/{name}/x0_{i}"));
            }
        }
        expected.insert(format!("/episode_cost/{name}"));
        for leaf in ["mean_cost", "points", "stderr_band", "error_bars"] {
            expected.insert(format!("/montecarlo/{name}/{leaf}"));
        }
    }
    assert!(!given.stages.is_empty(), "the spline family reports stages");
    for g in &given.stages {
        let i = g.x0_index.expect("stages followed by their steps");
        for s in &g.stages {
            for leaf in ["grid", "init", "spline"] {
                expected.insert(format!(
                    "/value_function/{}/x0_{i}/stage_{}/{leaf}",
                    g.controller.name(),
                    s.k
                ));
            }
        }
    }
    let expected: BTreeSet<&str> = expected.iter().map(String::as_str).collect();
    assert_eq!(rec.paths(), expected);

    assert_problem(rec, &config.problem);
    assert_y_flipped(rec);

    // Step series: one row per recorded step, the value the sink was given,
    // on the step's timelines.
    for &kind in &config.controllers {
        for i in 0..nx {
            let steps = given.steps_of(kind, i);
            assert_eq!(steps.len(), config.steps * recorded_runs, "{kind:?} x0_{i}");
            for (q, value) in QUANTITIES {
                let path = format!("/{q}/{}/x0_{i}", kind.name());
                let rows = rec.scalar_rows(&path);
                assert_eq!(rows.len(), config.steps * recorded_runs, "{path}");
                for (row, ev) in rows.iter().zip(&steps) {
                    assert_eq!(row.scalar(), value(ev), "{path} step {}", ev.step);
                    assert_eq!(row.time("step"), ev.step as i64, "{path}");
                    assert_eq!(row.time("tick"), ev.step as i64, "{path}");
                    assert_eq!(row.time("episode"), ev.episode as i64, "{path}");
                    assert_eq!(row.time("x0_index"), i as i64, "{path}");
                }
                let label = format!("{} x0[{i}]", kind.name());
                assert_series_style(rec, &path, kind, &label);
            }
        }
    }
    // The first series, spelled out: run 0 of 2, 4 steps.
    assert_eq!(rec.scalar_rows("/state/init/x0_0").len(), 4);

    // Episode costs: one per recorded run and x0, at the run's last tick,
    // without a step.
    for &kind in &config.controllers {
        let path = format!("/episode_cost/{}", kind.name());
        let costs: Vec<(u64, f64)> = given
            .episode_ends
            .iter()
            .filter(|(k, _, _)| *k == kind)
            .map(|&(_, m, c)| (m, c))
            .collect();
        let rows = rec.scalar_rows(&path);
        assert_eq!(rows.len(), nx * recorded_runs, "{path}");
        assert_eq!(costs.len(), rows.len(), "{path}");
        // In item order: run-major, then x0.
        for (item, (row, &(m, cost))) in rows.iter().zip(&costs).enumerate() {
            assert_eq!(row.scalar(), cost, "{path}");
            assert_eq!(
                row.timelines(),
                BTreeSet::from(["episode", "tick", "x0_index"]),
                "{path}"
            );
            assert_eq!(m as usize, item / nx);
            assert_eq!(row.time("episode"), m as i64);
            assert_eq!(row.time("x0_index"), (item % nx) as i64);
            assert_eq!(row.time("tick"), config.steps as i64 - 1);
        }
        assert_series_style(rec, &path, kind, kind.name());
    }

    // Value functions: the stages given, point for point.
    for g in &given.stages {
        let i = g.x0_index.unwrap();
        for s in &g.stages {
            let base = format!(
                "/value_function/{}/x0_{i}/stage_{}",
                g.controller.name(),
                s.k
            );
            assert_stage(rec, &base, s, g.episode, g.step, i);
        }
    }

    // Monte-Carlo curves: static, the report's mean cost at every x0.
    assert_eq!(given.summaries.len(), config.controllers.len());
    for s in &given.summaries {
        let report = result.controller(s.controller).expect("in the report");
        let mean: Vec<f64> = report.cost.iter().map(|w| w.mean()).collect();
        let stderr: Vec<f64> = report.cost.iter().map(|w| w.stderr()).collect();
        assert_eq!((&s.mean, &s.stderr), (&mean, &stderr));
        assert_eq!(
            s.x0,
            config.x0.iter().map(|x| x.first()).collect::<Vec<_>>()
        );
        assert!(mean.iter().chain(&stderr).all(|v| v.is_finite()));
        let pt = |i: usize, y: f64| [config.x0[i].first() as f32, y as f32];
        let curve: Vec<[f32; 2]> = (0..nx).map(|i| pt(i, mean[i])).collect();
        let (m, se): (Vec<f32>, Vec<f32>) =
            (0..nx).map(|i| (mean[i] as f32, stderr[i] as f32)).unzip();
        let x = |i: usize| config.x0[i].first() as f32;
        let base = format!("/montecarlo/{}", s.controller.name());
        let strip = rec.static_row(&format!("{base}/mean_cost"), "LineStrips2D:strips");
        assert_eq!(
            strip.strips(),
            std::slice::from_ref(&curve),
            "{base}/mean_cost"
        );
        assert_eq!(strip.strings("LineStrips2D:labels"), [s.controller.name()]);
        let points = rec.static_row(&format!("{base}/points"), "Points2D:positions");
        assert_eq!(points.positions(), curve, "{base}/points");
        let band = rec.static_row(&format!("{base}/stderr_band"), "LineStrips2D:strips");
        let upper: Vec<[f32; 2]> = (0..nx).map(|i| [x(i), m[i] + se[i]]).collect();
        let lower: Vec<[f32; 2]> = (0..nx).map(|i| [x(i), m[i] - se[i]]).collect();
        assert_eq!(band.strips(), [upper, lower], "{base}/stderr_band");
        let bars = rec.static_row(&format!("{base}/error_bars"), "LineStrips2D:strips");
        let segments: Vec<Vec<[f32; 2]>> = (0..nx)
            .map(|i| vec![[x(i), m[i] - se[i]], [x(i), m[i] + se[i]]])
            .collect();
        assert_eq!(bars.strips(), segments, "{base}/error_bars");
    }
}

/// One stage's three entities hold its grid values, its `G_k^init` points on
/// the spline, and the sampled spline over its domain.
fn assert_stage(rec: &Recording, base: &str, s: &StageView, episode: u64, step: usize, i: usize) {
    let one_row = |leaf: &str, component: &str| -> Row {
        let path = format!("{base}/{leaf}");
        let rows = rec.rows_with(&path, component);
        assert_eq!(rows.len(), 1, "{path}");
        let row = rows[0].clone();
        assert_eq!(row.time("episode"), episode as i64, "{path}");
        assert_eq!(row.time("step"), step as i64, "{path}");
        assert_eq!(row.time("x0_index"), i as i64, "{path}");
        row
    };
    let grid: Vec<[f32; 2]> = s
        .points
        .iter()
        .zip(&s.values)
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .map(|(&x, &y)| [x as f32, y as f32])
        .collect();
    assert!(!grid.is_empty(), "{base}: an empty grid");
    assert_eq!(
        one_row("grid", "Points2D:positions").positions(),
        grid,
        "{base}/grid"
    );

    let init = one_row("init", "Points2D:positions").positions();
    let strip = one_row("spline", "LineStrips2D:strips").strips();
    if !s.has_spline() {
        assert!(init.is_empty(), "{base}/init: {init:?}");
        assert_eq!(strip, [Vec::<[f32; 2]>::new()], "{base}/spline");
        return;
    }
    let (lo, hi) = s.spline.domain();
    let on_spline: Vec<[f32; 2]> = s
        .init
        .iter()
        .filter(|x| (lo..=hi).contains(*x))
        .map(|&x| [x as f32, s.spline.eval(x) as f32])
        .collect();
    assert!(!on_spline.is_empty(), "{base}: no init point in the domain");
    assert_eq!(init, on_spline, "{base}/init");
    assert_eq!(strip.len(), 1, "{base}/spline");
    let samples = &strip[0];
    assert!(samples.len() > 2, "{base}/spline: {samples:?}");
    assert_eq!(
        samples[0][0], lo as f32,
        "{base}/spline starts at the domain"
    );
    assert_eq!(
        samples[samples.len() - 1][0],
        hi as f32,
        "{base}/spline ends there"
    );
    assert!(
        samples.windows(2).all(|w| w[0][0] < w[1][0]),
        "{base}/spline"
    );
    for &[x, y] in samples {
        let j = s.spline.eval(f64::from(x));
        assert!(
            (f64::from(y) - j).abs() <= 1e-4 * (1.0 + j.abs()),
            "{base}/spline: J({x}) = {j}, logged {y}"
        );
    }
}

// ---------------------------------------------------------------------------
// An in-process viewer

/// What the server received.
#[derive(Default)]
struct Inbox {
    messages: Vec<LogMsgProto>,
    /// Write streams the clients closed (a finished sink closes its stream).
    closed_streams: usize,
}

/// The write side of Rerun's SDK protocol (`MessageProxyService`, the
/// service a viewer listens with), keeping every message.
#[derive(Clone, Default)]
struct Proxy(Arc<Mutex<Inbox>>);

#[tonic::async_trait]
impl MessageProxyService for Proxy {
    async fn write_messages(
        &self,
        request: tonic::Request<tonic::Streaming<WriteMessagesRequest>>,
    ) -> Result<tonic::Response<WriteMessagesResponse>, tonic::Status> {
        let mut stream = request.into_inner();
        while let Some(req) = stream.message().await? {
            let msg = req
                .log_msg
                .ok_or_else(|| tonic::Status::invalid_argument("a request without a message"))?;
            self.0.lock().unwrap().messages.push(msg);
        }
        self.0.lock().unwrap().closed_streams += 1;
        Ok(tonic::Response::new(WriteMessagesResponse {}))
    }

    type ReadMessagesStream =
        tonic::codegen::tokio_stream::Empty<Result<ReadMessagesResponse, tonic::Status>>;

    async fn read_messages(
        &self,
        _: tonic::Request<ReadMessagesRequest>,
    ) -> Result<tonic::Response<Self::ReadMessagesStream>, tonic::Status> {
        Err(tonic::Status::unimplemented("a write-only test server"))
    }

    async fn write_table(
        &self,
        _: tonic::Request<WriteTableRequest>,
    ) -> Result<tonic::Response<WriteTableResponse>, tonic::Status> {
        Err(tonic::Status::unimplemented("a write-only test server"))
    }

    type ReadTablesStream =
        tonic::codegen::tokio_stream::Empty<Result<ReadTablesResponse, tonic::Status>>;

    async fn read_tables(
        &self,
        _: tonic::Request<ReadTablesRequest>,
    ) -> Result<tonic::Response<Self::ReadTablesStream>, tonic::Status> {
        Err(tonic::Status::unimplemented("a write-only test server"))
    }
}

/// A Rerun gRPC server on a free loopback port, in this process. Stopping it
/// drops its runtime: the listener and every connection close at once, as
/// when a viewer is closed.
struct Server {
    port: u16,
    inbox: Arc<Mutex<Inbox>>,
    runtime: Option<tokio::runtime::Runtime>,
}

impl Server {
    /// Listens before it returns (the port is bound here, not looked up
    /// free and bound later).
    fn start() -> Server {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .expect("a tokio runtime");
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind a loopback port");
        let port = listener.local_addr().expect("local address").port();
        listener.set_nonblocking(true).expect("non-blocking");
        let incoming = {
            let _context = runtime.enter();
            let listener = tokio::net::TcpListener::from_std(listener).expect("tokio listener");
            tonic::transport::server::TcpIncoming::from(listener)
        };
        let proxy = Proxy::default();
        let inbox = Arc::clone(&proxy.0);
        let service = MessageProxyServiceServer::new(proxy).max_decoding_message_size(usize::MAX);
        runtime.spawn(async move {
            tonic::transport::Server::builder()
                .serve_with_incoming(service, incoming)
                .await
                .expect("the test server");
        });
        Server {
            port,
            inbox,
            runtime: Some(runtime),
        }
    }

    fn url(&self) -> String {
        url(self.port)
    }

    fn closed_streams(&self) -> usize {
        self.inbox.lock().unwrap().closed_streams
    }

    fn message_count(&self) -> usize {
        self.inbox.lock().unwrap().messages.len()
    }

    /// What arrived so far, decoded as the viewer decodes it.
    fn received(&self) -> Recording {
        let mut apps = CachingApplicationIdInjector::default();
        let messages: Vec<LogMsg> = self
            .inbox
            .lock()
            .unwrap()
            .messages
            .iter()
            .map(|m| {
                let apps: &mut dyn ApplicationIdInjector = &mut apps;
                m.to_application((apps, None)).expect("a decodable message")
            })
            .collect();
        Recording::from_messages(messages)
    }

    fn stop(&mut self) {
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_timeout(Duration::from_secs(2));
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Polls `done` until it holds, for at most `limit`.
fn wait_until(limit: Duration, what: &str, mut done: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !done() {
        assert!(t0.elapsed() < limit, "waited {limit:?} for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

// ---------------------------------------------------------------------------

fn warnings_to(log: &Arc<Mutex<Vec<String>>>) -> Box<dyn FnMut(&str) + Send> {
    let log = Arc::clone(log);
    Box::new(move |msg| log.lock().unwrap().push(msg.to_string()))
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port()
}

fn url(port: u16) -> String {
    format!("rerun+http://127.0.0.1:{port}/proxy")
}

/// A synthetic dashboard step: x, u and the costs are functions of k.
fn step(controller: ControllerKind, episode: u64, step: usize) -> StepEvent {
    StepEvent {
        controller,
        episode,
        x0_index: 0,
        step,
        x: State::scalar((step as f64 * 0.3).sin()),
        u: Control::scalar(-0.1 * step as f64),
        stage_cost: 0.5,
        seconds: 1e-5,
    }
}

fn leftovers(dir: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(dir)
        .expect("read dir")
        .map(|e| e.expect("entry").path())
        .collect()
}

#[test]
fn targets_parse_with_clear_errors() {
    assert_eq!("spawn".parse::<RerunTarget>().unwrap(), RerunTarget::Spawn);
    assert_eq!(
        "connect".parse::<RerunTarget>().unwrap(),
        RerunTarget::Connect(rerun_sink::DEFAULT_URL.to_string())
    );
    assert_eq!(
        "connect=rerun+http://127.0.0.1:9000/proxy"
            .parse::<RerunTarget>()
            .unwrap(),
        RerunTarget::Connect("rerun+http://127.0.0.1:9000/proxy".to_string())
    );
    assert_eq!(
        "save=out/run.rrd".parse::<RerunTarget>().unwrap(),
        RerunTarget::Save(PathBuf::from("out/run.rrd"))
    );
    for (bad, says) in [
        ("", "expected spawn, connect"),
        ("viewer", "expected spawn, connect"),
        ("save", "save=PATH"),
        ("save=", "save=PATH"),
        ("spawn=1", "no value"),
        ("connect=http://127.0.0.1:9876", "rerun+http://"),
        ("connect=rerun+http://127.0.0.1:9876", "--rerun connect URL"),
    ] {
        let err = bad.parse::<RerunTarget>().expect_err(bad).to_string();
        assert!(err.contains(says), "{bad:?} gave {err:?}");
    }
    let t: RerunTarget = "save=a.rrd".parse().unwrap();
    assert_eq!(t.to_string(), "save=a.rrd");
}

#[test]
fn bench_recording_decodes_to_what_the_sink_was_given() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bench.rrd");
    let target = RerunTarget::Save(path.clone());
    target.check().expect("writable");
    let log = Arc::new(Mutex::new(Vec::new()));
    let mut sink = rerun_sink::open_with_warnings(&target, "mpclab-bench", warnings_to(&log));
    assert!(sink.is_active());
    let bench = run_bench(&mut sink);
    assert!(!path.exists(), "the file appears only when finished");
    sink.finish();
    assert!(log.lock().unwrap().is_empty(), "{:?}", log.lock().unwrap());
    assert_eq!(
        leftovers(dir.path()),
        vec![path.clone()],
        "no temp file left"
    );
    use std::os::unix::fs::PermissionsExt as _;
    let mode = std::fs::metadata(&path).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o644, "a recording is readable by others");

    let rec = Recording::read(&path);
    assert_bench_recording(&rec, &bench, "mpclab-bench");
}

#[test]
fn dashboard_recording_has_episode_timelines() {
    const EPISODES: u64 = 2;
    const STEPS: usize = 5;
    const COST: f64 = 3.0;
    let kinds = [ControllerKind::Init, ControllerKind::Dp11];
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tui.rrd");
    let problem = Problem::thesis(Plant::shifted_sine(), 0.5).unwrap();
    let mut sink = rerun_sink::open(&RerunTarget::Save(path.clone()), "mpclab");
    sink.on_problem(&problem);
    for episode in 0..EPISODES {
        for k in 0..STEPS {
            for kind in kinds {
                sink.on_step(&step(kind, episode, k));
            }
        }
        // Only init finishes its episodes.
        sink.on_episode_end(ControllerKind::Init, episode, COST);
    }
    sink.finish();

    let rec = Recording::read(&path);
    rec.assert_sound("mpclab");
    let mut expected: BTreeSet<String> = flipped_roots().into_iter().collect();
    expected.insert("/problem".into());
    expected.insert("/episode_cost/init".into());
    for kind in kinds {
        for (q, _) in QUANTITIES {
            expected.insert(format!("/{q}/{}/x0_0", kind.name()));
        }
    }
    let expected: BTreeSet<&str> = expected.iter().map(String::as_str).collect();
    assert_eq!(rec.paths(), expected);
    assert_eq!(
        rec.timelines(),
        BTreeSet::from(["episode", "step", "tick", "x0_index"])
    );
    assert_problem(&rec, &problem);
    assert_y_flipped(&rec);

    // Episode e's steps are ticks e * STEPS .. e * STEPS + STEPS - 1: each
    // episode starts one past the last tick of the one before.
    let tick = |episode: u64, k: usize| (episode as usize * STEPS + k) as i64;
    for kind in kinds {
        for (q, value) in QUANTITIES {
            let path = format!("/{q}/{}/x0_0", kind.name());
            let rows = rec.scalar_rows(&path);
            assert_eq!(rows.len(), EPISODES as usize * STEPS, "{path}");
            let sent = (0..EPISODES).flat_map(|e| (0..STEPS).map(move |k| (e, k)));
            for (row, (e, k)) in rows.iter().zip(sent) {
                assert_eq!(row.scalar(), value(&step(kind, e, k)), "{path} {e}/{k}");
                assert_eq!(row.time("tick"), tick(e, k), "{path} {e}/{k}");
                assert_eq!(row.time("episode"), e as i64, "{path}");
                assert_eq!(row.time("step"), k as i64, "{path}");
                assert_eq!(row.time("x0_index"), 0, "{path}");
            }
            assert_series_style(&rec, &path, kind, &format!("{} x0[0]", kind.name()));
        }
    }
    // The x values in full, as step() makes them.
    let xs: Vec<f64> = rec
        .scalar_rows("/state/dp11/x0_0")
        .iter()
        .map(|r| r.scalar())
        .collect();
    let sin: Vec<f64> = (0..2 * STEPS)
        .map(|j| ((j % STEPS) as f64 * 0.3).sin())
        .collect();
    assert_eq!(xs, sin);

    // An episode's cost sits at its last tick, without a step.
    let costs = rec.scalar_rows("/episode_cost/init");
    assert_eq!(costs.len(), EPISODES as usize);
    for (e, row) in (0..EPISODES).zip(costs) {
        assert_eq!(row.scalar(), COST);
        assert_eq!(
            row.timelines(),
            BTreeSet::from(["episode", "tick", "x0_index"])
        );
        assert_eq!(row.time("tick"), tick(e, STEPS - 1));
        assert_eq!(row.time("episode"), e as i64);
        assert_eq!(row.time("x0_index"), 0);
    }
    assert_series_style(&rec, "/episode_cost/init", ControllerKind::Init, "init");
}

/// Entry j of a step's state or control.
type Entry = fn(&StepEvent, usize) -> f64;

/// A Monte-Carlo case of the two-state, two-control `sine-pair` plant
/// recorded through `sink` by the real collector (init and tree, which run
/// in several dimensions).
fn run_bench_nd(sink: &mut dyn Sink) -> Bench {
    let plant = Plant::from_name("sine-pair").unwrap();
    let config = McConfig {
        problem: Problem::of_plant(plant.clone()).expect("problem"),
        x0: vec![
            State::from_slice(&[-1.0, 0.5]),
            State::from_slice(&[0.5, -0.5]),
        ],
        runs: 2,
        steps: 4,
        seed: 7,
        controllers: vec![ControllerKind::Init, ControllerKind::Tree],
        threads: 1,
        limited_runs: Vec::new(),
        record_runs: 1,
        controller_options: Default::default(),
    };
    let mut tee = Tee {
        inner: sink,
        given: Given::default(),
    };
    let result = montecarlo::run(&config, &mut tee, &mut |_, _| {}).expect("monte carlo");
    Bench {
        config,
        result,
        given: tee.given,
    }
}

#[test]
fn a_two_state_recording_has_a_series_per_state_and_control_and_a_phase_plane() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nd.rrd");
    let log = Arc::new(Mutex::new(Vec::new()));
    let target = RerunTarget::Save(path.clone());
    let mut sink = rerun_sink::open_with_warnings(&target, "mpclab-bench", warnings_to(&log));
    let bench = run_bench_nd(&mut sink);
    sink.finish();
    assert!(log.lock().unwrap().is_empty(), "{:?}", log.lock().unwrap());
    let Bench {
        config,
        result,
        given,
    } = &bench;
    let rec = Recording::read(&path);
    rec.assert_sound_with(
        "mpclab-bench",
        &[("2D", "phase plane (x1, x2)", "/phase_plane")],
    );
    let nx = config.x0.len();
    let (states, controls) = (["x1", "x2"], ["u1", "u2"]);

    // Exactly these entities: per controller and x0 a series per state and
    // per control (none on their parents), the stage cost and time, the
    // phase-plane strip; the episode costs and Monte-Carlo curves; the y
    // flips (the phase plane's too), the target point and the problem.
    let mut expected: BTreeSet<String> = flipped_roots().into_iter().collect();
    for p in ["/problem", "/phase_plane", "/phase_plane/x_ref"] {
        expected.insert(p.into());
    }
    for kind in &config.controllers {
        let name = kind.name();
        for i in 0..nx {
            for s in states {
                expected.insert(format!("/state/{name}/x0_{i}/{s}"));
            }
            for c in controls {
                expected.insert(format!("/control/{name}/x0_{i}/{c}"));
            }
            expected.insert(format!("/stage_cost/{name}/x0_{i}"));
            expected.insert(format!("/step_time_us/{name}/x0_{i}"));
            expected.insert(format!("/phase_plane/{name}/x0_{i}"));
        }
        expected.insert(format!("/episode_cost/{name}"));
        for leaf in ["mean_cost", "points", "stderr_band", "error_bars"] {
            expected.insert(format!("/montecarlo/{name}/{leaf}"));
        }
    }
    let expected: BTreeSet<&str> = expected.iter().map(String::as_str).collect();
    assert_eq!(rec.paths(), expected);
    assert_eq!(
        rec.timelines(),
        BTreeSet::from(["episode", "step", "tick", "x0_index"])
    );
    assert_y_flipped(&rec);
    let flip = rec.static_row("/phase_plane", "Transform3D:scale");
    let scale =
        rerun::components::Scale3D::from_arrow(flip.cell("Transform3D:scale")).expect("Scale3D");
    assert_eq!(scale[0].0 .0, [1.0, -1.0, 1.0]);

    // The problem: the plant's states, controls, dynamics and cost.
    let text = rec
        .static_row("/problem", "TextDocument:text")
        .string("TextDocument:text");
    for line in [
        "| plant | sine-pair |",
        "| states | x1, x2 |",
        "| controls | u1, u2 |",
        "| dynamics | `x1+ = sin(3*pi*x1/4) + u1, x2+ = sin(3*pi*x2/4) + u2` |",
        "| sigma | (0.2, 0.2) |",
        "| horizon N | 5 |",
        "| Q | diag(1, 1) |",
        "| R | diag(2, 2) |",
        "| P | diag(1, 1) |",
        "| x_ref | (0, 0) |",
        "| u_ref | (0, 0) |",
    ] {
        assert!(text.contains(line), "{line:?} not in {text:?}");
    }
    assert!(!text.contains("| a |"), "{text}");

    // The target, static.
    let target = rec.static_row("/phase_plane/x_ref", "Points2D:positions");
    assert_eq!(target.positions(), [[0.0, 0.0]]);

    for &kind in &config.controllers {
        let name = kind.name();
        for i in 0..nx {
            let steps = given.steps_of(kind, i);
            assert_eq!(steps.len(), config.steps, "{name} x0_{i}");
            assert_eq!(steps[0].x, config.x0[i]);
            let entries: [(&str, &str, Entry); 2] = [
                ("state", "x", |e, j| e.x[j]),
                ("control", "u", |e, j| e.u[j]),
            ];
            for (q, prefix, value) in entries {
                for j in 0..2 {
                    let path = format!("/{q}/{name}/x0_{i}/{prefix}{}", j + 1);
                    let rows = rec.scalar_rows(&path);
                    assert_eq!(rows.len(), config.steps, "{path}");
                    for (row, ev) in rows.iter().zip(&steps) {
                        assert_eq!(row.scalar(), value(ev, j), "{path} step {}", ev.step);
                        assert_eq!(row.time("step"), ev.step as i64, "{path}");
                        assert_eq!(row.time("x0_index"), i as i64, "{path}");
                    }
                    let label = format!("{name} x0[{i}] {prefix}{}", j + 1);
                    assert_series_style(&rec, &path, kind, &label);
                }
            }
            // The phase plane: at step k, the strip of (x1, x2) over steps
            // 0..=k, in the controller's colour.
            let path = format!("/phase_plane/{name}/x0_{i}");
            let rows = rec.rows_with(&path, "LineStrips2D:strips");
            assert_eq!(rows.len(), config.steps, "{path}");
            for (k, row) in rows.iter().enumerate() {
                assert_eq!(row.time("step"), k as i64, "{path}");
                let want: Vec<[f32; 2]> = steps[..=k]
                    .iter()
                    .map(|e| [e.x[0] as f32, e.x[1] as f32])
                    .collect();
                assert_eq!(row.strips(), [want], "{path} step {k}");
                let (r, g, b) = rgb(kind);
                assert_eq!(
                    row.colors("LineStrips2D:colors"),
                    [rerun::Color::from_rgb(r, g, b)]
                );
                assert_eq!(
                    row.strings("LineStrips2D:labels"),
                    [format!("{name} x0[{i}]")]
                );
            }
        }
        // Monte-Carlo curves over the index of x0 in the list.
        let report = result.controller(kind).expect("in the report");
        let mean: Vec<[f32; 2]> = report
            .cost
            .iter()
            .enumerate()
            .map(|(i, w)| [i as f32, w.mean() as f32])
            .collect();
        let strip = rec.static_row(
            &format!("/montecarlo/{name}/mean_cost"),
            "LineStrips2D:strips",
        );
        assert_eq!(strip.strips(), [mean]);
    }
}

/// The dashboard switching from the thesis' plant to one of two states: the
/// blueprint is sent again, once, with the phase plane; the thesis' series
/// keep their paths and the two-state ones go below them.
#[test]
fn a_switch_to_a_two_state_plant_sends_the_blueprint_again_with_the_phase_plane() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("switch.rrd");
    let mut sink = rerun_sink::open(&RerunTarget::Save(path.clone()), "mpclab");
    sink.on_problem(&Problem::thesis(Plant::sine(), 0.2).unwrap());
    sink.on_step(&step(ControllerKind::Init, 0, 0));
    let chain = Problem::of_plant(Plant::from_name("sine-chain").unwrap()).unwrap();
    sink.on_problem(&chain);
    sink.on_problem(&chain);
    let mut ev = step(ControllerKind::Init, 1, 0);
    ev.x = State::from_slice(&[0.25, -0.5]);
    sink.on_step(&ev);
    sink.finish();

    let rec = Recording::read(&path);
    assert!(rec.errors.is_empty(), "{:#?}", rec.errors);
    assert_eq!(rec.activations.len(), 2, "{:?}", rec.activations);
    assert!(rec.activations.iter().all(|a| a.make_active));
    assert_ne!(
        rec.activations[0].blueprint_id,
        rec.activations[1].blueprint_id
    );
    let phase_views = rec
        .blueprint
        .values()
        .flatten()
        .filter(|r| r.cells.contains_key("ViewBlueprint:space_origin"))
        .filter(|r| r.string("ViewBlueprint:space_origin") == "/phase_plane")
        .map(|r| r.string("ViewBlueprint:display_name"))
        .collect::<Vec<_>>();
    assert_eq!(phase_views, ["phase plane (x1, x2)"]);
    for p in [
        "/state/init/x0_0",
        "/control/init/x0_0",
        "/state/init/x0_0/x1",
        "/state/init/x0_0/x2",
        "/control/init/x0_0/u",
        "/phase_plane/init/x0_0",
        "/phase_plane/x_ref",
    ] {
        assert!(rec.paths().contains(p), "{p} not in {:?}", rec.paths());
    }
    let x2 = rec.scalar_rows("/state/init/x0_0/x2");
    assert_eq!(x2.len(), 1);
    assert_eq!(x2[0].scalar(), -0.5);
    assert_eq!(
        rec.scalar_rows("/state/init/x0_0").len(),
        1,
        "the sine step"
    );
    let strip = rec.rows_with("/phase_plane/init/x0_0", "LineStrips2D:strips");
    assert_eq!(strip.len(), 1);
    assert_eq!(strip[0].strips(), [vec![[0.25, -0.5]]]);
}

#[test]
fn an_unfinished_save_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cut.rrd");
    {
        let mut sink = rerun_sink::open(&RerunTarget::Save(path.clone()), "mpclab-bench");
        for k in 0..50 {
            sink.on_step(&step(ControllerKind::Spline, 0, k));
        }
        // Dropped without finish(), as when the run fails.
    }
    assert!(
        leftovers(dir.path()).is_empty(),
        "left behind: {:?}",
        leftovers(dir.path())
    );
}

#[test]
fn unwritable_save_paths_fail_the_check() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, b"x").unwrap();
    for bad in [
        dir.path().to_path_buf(),
        dir.path().join("missing-dir").join("run.rrd"),
        file.join("run.rrd"),
    ] {
        let err = RerunTarget::Save(bad.clone())
            .check()
            .expect_err(&bad.display().to_string());
        assert!(
            matches!(err, mpclab::Error::Invalid { .. }),
            "{bad:?}: {err:?}"
        );
        assert!(err.to_string().contains("--rerun save path"), "{err}");
    }
    let missing = RerunTarget::Save(dir.path().join("no-such-dir").join("run.rrd"));
    let err = missing.check().unwrap_err().to_string();
    assert!(err.contains("does not exist"), "{err}");
    assert!(RerunTarget::Save(dir.path().join("ok.rrd")).check().is_ok());
    assert!(RerunTarget::Spawn.check().is_ok());
    assert_eq!(leftovers(dir.path()), vec![file], "check leaves nothing");
}

#[test]
fn a_refused_connect_warns_once_and_the_run_goes_on() {
    let port = free_port();
    let log = Arc::new(Mutex::new(Vec::new()));
    let t0 = Instant::now();
    let target = RerunTarget::Connect(url(port));
    let mut sink = rerun_sink::open_with_warnings(&target, "mpclab-bench", warnings_to(&log));
    assert!(
        t0.elapsed() < Duration::from_secs(5),
        "open took {:?}",
        t0.elapsed()
    );
    assert!(!sink.is_active());
    run_bench(&mut sink);
    sink.finish();
    let log = log.lock().unwrap();
    assert_eq!(log.len(), 1, "{log:?}");
    assert!(log[0].contains("no Rerun viewer at"), "{}", log[0]);
    assert!(log[0].contains("goes on"), "{}", log[0]);
    assert!(t0.elapsed() < Duration::from_secs(10));
}

#[test]
fn streams_to_a_local_headless_server() {
    let mut server = Server::start();
    let log = Arc::new(Mutex::new(Vec::new()));
    let target = RerunTarget::Connect(server.url());
    let mut sink = rerun_sink::open_with_warnings(&target, "mpclab-bench", warnings_to(&log));
    assert!(sink.is_active(), "{:?}", log.lock().unwrap());
    let bench = run_bench(&mut sink);
    sink.finish();
    assert!(log.lock().unwrap().is_empty(), "{:?}", log.lock().unwrap());
    // A finished sink closes its stream once the server has taken it all.
    wait_until(Duration::from_secs(10), "the stream to close", || {
        server.closed_streams() == 1
    });
    let rec = server.received();
    server.stop();
    assert_bench_recording(&rec, &bench, "mpclab-bench");
}

#[test]
fn a_viewer_closed_mid_stream_warns_once_and_the_run_goes_on() {
    let mut server = Server::start();
    let log = Arc::new(Mutex::new(Vec::new()));
    let target = RerunTarget::Connect(server.url());
    let mut sink = rerun_sink::open_with_warnings(&target, "mpclab", warnings_to(&log));
    assert!(sink.is_active());
    let mut sent = Vec::new();
    for k in 0..20 {
        let ev = step(ControllerKind::Init, 0, k);
        sink.on_step(&ev);
        sent.push(ev);
        std::thread::sleep(Duration::from_millis(10));
    }
    // The viewer has data when it goes: the stop is mid-stream.
    wait_until(Duration::from_secs(10), "data at the server", || {
        server.received().data.contains_key("/state/init/x0_0")
    });
    let received = server.received();
    let before = server.message_count();
    server.stop();

    let mut k = sent.len();
    let t0 = Instant::now();
    while sink.is_active() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the sink did not notice the viewer was gone"
        );
        sink.on_step(&step(ControllerKind::Init, 0, k));
        k += 1;
        std::thread::sleep(Duration::from_millis(20));
    }
    // Later events are dropped, quickly, without more warnings.
    let t1 = Instant::now();
    for _ in 0..1000 {
        sink.on_step(&step(ControllerKind::Init, 1, k));
        k += 1;
    }
    sink.finish();
    assert!(t1.elapsed() < Duration::from_secs(2), "{:?}", t1.elapsed());
    let log = log.lock().unwrap();
    assert_eq!(log.len(), 1, "{log:?}");
    assert!(log[0].contains("went away"), "{}", log[0]);

    // What the viewer got before it went is the start of what was sent.
    assert!(received.errors.is_empty(), "{:?}", received.errors);
    let xs: Vec<f64> = received
        .scalar_rows("/state/init/x0_0")
        .iter()
        .map(|r| r.scalar())
        .collect();
    assert!(!xs.is_empty() && xs.len() <= sent.len(), "{xs:?}");
    let sent_xs: Vec<f64> = sent[..xs.len()].iter().map(|e| e.x.first()).collect();
    assert_eq!(xs, sent_xs);
    assert_eq!(
        server.message_count(),
        before,
        "nothing arrives after the stop"
    );
}

/// With no `rerun` on PATH, `--rerun spawn` warns once, with the install
/// command, and the benchmark runs to the end. (PATH is process-wide, so
/// the real binary runs with an empty one.) A viewer already listening on
/// the default port is reused instead.
#[test]
fn spawn_without_a_viewer_on_path_warns() {
    let empty = tempfile::tempdir().unwrap();
    let viewer_running = TcpStream::connect(("127.0.0.1", 9876)).is_ok();
    let out = Command::new(env!("CARGO_BIN_EXE_mpclab"))
        .args([
            "bench",
            "--runs",
            "2",
            "--steps",
            "2",
            "--x0=0",
            "--controllers",
            "init",
            "--quiet",
            "--out",
            "report.json",
            "--rerun",
            "spawn",
        ])
        .current_dir(empty.path())
        .env("PATH", empty.path())
        .stdin(Stdio::null())
        .output()
        .expect("run mpclab");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "mpclab bench failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    // The run went to the end: its report is written.
    let report = std::fs::read_to_string(empty.path().join("report.json")).expect("the report");
    let report: serde_json::Value = serde_json::from_str(&report).expect("a JSON report");
    assert!(report.is_object(), "{report}");
    if viewer_running {
        assert!(!stderr.contains("no `rerun` viewer on PATH"), "{stderr}");
        return;
    }
    let warnings: Vec<&str> = stderr.lines().filter(|l| l.contains("warning")).collect();
    assert_eq!(warnings.len(), 1, "{stderr}");
    for says in [
        "no `rerun` viewer on PATH",
        "pip install rerun-sdk==0.36.3",
        "the run goes on",
    ] {
        assert!(
            warnings[0].contains(says),
            "{says:?} not in {}",
            warnings[0]
        );
    }
    assert_eq!(
        leftovers(empty.path()),
        [empty.path().join("report.json")],
        "spawn writes no file"
    );
}
