//! The link to the viewer: spawning or probing it, the gRPC client that
//! drops data once the viewer is gone, and the file a recording goes to.

use std::io::ErrorKind;
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rerun::external::re_uri::{ProxyUri, RedapUri};
use rerun::log::LogMsg;
use rerun::sink::{FileSink, GrpcSink, GrpcSinkConnectionState, LogSink, SinkFlushError};
use rerun::{RecordingStream, RecordingStreamBuilder};

use super::target::reserve_temp;
use super::{
    RerunTarget, CONNECT_GRACE, DEFAULT_PORT, DEFAULT_URL, PROBE_TIMEOUT, RERUN_SDK_VERSION,
    SPAWN_TIMEOUT,
};
use crate::error::{Error, Result};

/// How the stream reaches its destination.
pub(super) enum Link {
    /// A gRPC client; its state tells whether the viewer is still there.
    Grpc(Arc<GrpcSink>),
    /// A recording to `temp`, renamed to `path` by `finish`.
    File {
        temp: tempfile::TempPath,
        path: PathBuf,
    },
}

pub(super) fn connect(
    target: &RerunTarget,
    app_id: &str,
) -> std::result::Result<(RecordingStream, Option<Link>), String> {
    let builder = RecordingStreamBuilder::new(rerun::ApplicationId::new_or_unknown(app_id))
        .recording_name(app_id.to_string());
    match target {
        RerunTarget::Save(path) => {
            let temp =
                reserve_temp(path).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            let file = FileSink::new(temp.to_path_buf())
                .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            let rec = stream_with_sink(builder, Box::new(file))?;
            let link = Link::File {
                temp,
                path: path.clone(),
            };
            Ok((rec, Some(link)))
        }
        RerunTarget::Connect(url) => {
            let uri = proxy_uri(url).map_err(|e| e.to_string())?;
            probe(&uri).map_err(|e| format!("no Rerun viewer at {url} ({e})"))?;
            grpc_stream(builder, uri)
        }
        RerunTarget::Spawn => {
            let uri = proxy_uri(DEFAULT_URL).map_err(|e| e.to_string())?;
            if probe(&uri).is_err() {
                spawn_viewer()?;
            }
            grpc_stream(builder, uri)
        }
    }
}

fn grpc_stream(
    builder: RecordingStreamBuilder,
    uri: ProxyUri,
) -> std::result::Result<(RecordingStream, Option<Link>), String> {
    let grpc = Arc::new(GrpcSink::new(uri));
    let rec = stream_with_sink(
        builder,
        Box::new(WatchedGrpc {
            inner: Arc::clone(&grpc),
        }),
    )?;
    Ok((rec, Some(Link::Grpc(grpc))))
}

fn stream_with_sink(
    builder: RecordingStreamBuilder,
    sink: Box<dyn LogSink>,
) -> std::result::Result<RecordingStream, String> {
    let (_enabled, store_info, properties, batcher, hooks, _blueprint) = builder.into_args();
    RecordingStream::new(store_info, properties, batcher, hooks, sink)
        .map_err(|e| format!("cannot start the recording: {e}"))
}

/// Parses a gRPC proxy URL the way the SDK does.
pub(super) fn proxy_uri(url: &str) -> Result<ProxyUri> {
    match url.parse::<RedapUri>() {
        Ok(RedapUri::Proxy(uri)) => Ok(uri),
        Ok(_) => Err(Error::invalid(
            "--rerun connect URL",
            format!("'{url}' is not a viewer's address (expected rerun+http://HOST:PORT/proxy)"),
        )),
        Err(e) => Err(Error::invalid(
            "--rerun connect URL",
            format!("'{url}': {e}"),
        )),
    }
}

/// Is something listening at the URL's address? The SDK's client retries
/// for ever and blocks once its queue is full, so a refused connection is
/// caught here, before any data is queued.
fn probe(uri: &ProxyUri) -> std::io::Result<()> {
    let host = uri.origin.host.to_string();
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let addrs: Vec<SocketAddr> = (host, uri.origin.port).to_socket_addrs()?.collect();
    let mut last = std::io::Error::new(ErrorKind::NotFound, "the host has no address");
    for addr in addrs {
        match TcpStream::connect_timeout(&addr, PROBE_TIMEOUT) {
            Ok(_) => return Ok(()),
            Err(e) => last = e,
        }
    }
    Err(last)
}

/// Starts `rerun` from PATH on the default port, its output discarded (it
/// would garble the dashboard), in its own process group (so Ctrl-C in the
/// terminal leaves it open), and waits until it listens.
fn spawn_viewer() -> std::result::Result<(), String> {
    use std::os::unix::process::CommandExt as _;
    let mut child = Command::new("rerun")
        .arg(format!("--port={DEFAULT_PORT}"))
        .arg("--memory-limit=75%")
        .arg("--expect-data-soon")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .process_group(0)
        .spawn()
        .map_err(|e| match e.kind() {
            ErrorKind::NotFound => format!(
                "no `rerun` viewer on PATH (install it: pip install rerun-sdk=={RERUN_SDK_VERSION})"
            ),
            _ => format!("cannot start the `rerun` viewer: {e}"),
        })?;
    let addr = SocketAddr::from(([127, 0, 0, 1], DEFAULT_PORT));
    let t0 = Instant::now();
    while t0.elapsed() < SPAWN_TIMEOUT {
        if let Ok(Some(status)) = child.try_wait() {
            // The launcher may fork the viewer and exit; only a failure counts.
            if !status.success() {
                return Err(format!(
                    "the `rerun` viewer exited at start ({status}; no display?)"
                ));
            }
        }
        if TcpStream::connect_timeout(&addr, PROBE_TIMEOUT).is_ok() {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    Err(format!(
        "the `rerun` viewer did not listen on port {DEFAULT_PORT} within {} s",
        SPAWN_TIMEOUT.as_secs()
    ))
}

/// Forwards to the gRPC client while its connection is usable and drops
/// messages once it is not, so a vanished viewer never blocks the stream.
pub(super) struct WatchedGrpc {
    inner: Arc<GrpcSink>,
}

impl WatchedGrpc {
    fn usable(&self) -> bool {
        connection_usable(self.inner.status())
    }
}

pub(super) fn connection_usable(state: GrpcSinkConnectionState) -> bool {
    match state {
        GrpcSinkConnectionState::Connected => true,
        GrpcSinkConnectionState::Connecting { started } => started.elapsed() < CONNECT_GRACE,
        GrpcSinkConnectionState::Disconnected(_) => false,
    }
}

impl LogSink for WatchedGrpc {
    fn send(&self, msg: LogMsg) {
        if self.usable() {
            self.inner.send(msg);
        }
    }

    fn flush_blocking(&self, timeout: Duration) -> std::result::Result<(), SinkFlushError> {
        if self.usable() {
            self.inner.flush_blocking(timeout)
        } else {
            Err(SinkFlushError::failed("the viewer is gone"))
        }
    }

    fn default_batcher_config(&self) -> rerun::log::ChunkBatcherConfig {
        self.inner.default_batcher_config()
    }
}
