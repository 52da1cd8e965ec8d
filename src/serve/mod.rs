//! `vibc serve`: the model as a live page in the browser. A local HTTP
//! server (axum on tokio) serves the page, whose assets are compiled into
//! the binary, and a JSON API that the page calls: the model's
//! description, simulations, modes and frequency responses with the
//! gauges' values, recompilation when a structural parameter changes or
//! the model's files change on disk.
//!
//! In: the command line's `ServeArgs`. Out: a server on the printed URL
//! until the process is stopped; the model's diagnostics on the page and
//! on standard error.
//!
//! Must not: read anything but the model, the libraries and data files it
//! loads (the compiler's and runtime's reads), or write anything but the
//! runtime's cache of compiled C code; answer a request whose `Host` or
//! `Origin` is not this server's (DNS rebinding); compute on the async
//! threads (the model's worker thread does, see `worker`).

mod guard;
mod info;
mod page;
mod worker;

use crate::error::{CliError, CliResult};
use crate::Input;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use clap::Args;
use serde_json::{json, Value};
use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;
use std::sync::{Arc, RwLock};
use std::time::SystemTime;
use vib_runtime::CancelToken;
use worker::{ApiError, CompileFailure, Counters, Request, Worker};

/// `vibc serve`.
#[derive(Args)]
pub struct ServeArgs {
    #[command(flatten)]
    input: Input,
    /// The port to listen on (0: any free port; the URL printed says which).
    #[arg(long, default_value_t = 8421)]
    port: u16,
    /// The address to listen on. Anything but a loopback address lets
    /// other machines run the model: vibc warns.
    #[arg(long, default_value = "127.0.0.1")]
    host: IpAddr,
    /// Another host name the page may be opened as (a `Host` header to
    /// accept besides the address and `localhost`; repeatable).
    #[arg(long = "allow-host", value_name = "NAME")]
    allow_host: Vec<String>,
    /// Open the page in the default browser (`xdg-open`).
    #[arg(long)]
    open: bool,
}

/// The server's state, shared by every request.
struct App {
    input: Input,
    allowed: guard::Allowed,
    counters: Arc<Counters>,
    current: RwLock<Current>,
    /// One compilation at a time.
    compiling: tokio::sync::Mutex<()>,
}

/// The model being served and what its last compilation said.
struct Current {
    /// Counts compilations, so that the page knows when to fetch again.
    version: u64,
    /// The last model that compiled (kept when a later compilation fails).
    worker: Option<Arc<Worker>>,
    /// Why the last compilation failed, if it did.
    failure: Option<CompileFailure>,
    /// The structural overrides of the page, as `name=value`.
    set: Vec<String>,
    /// The files read and their modification times, to notice edits.
    stamps: Vec<(PathBuf, Option<SystemTime>)>,
}

fn stamp(files: &[PathBuf]) -> Vec<(PathBuf, Option<SystemTime>)> {
    files.iter().map(|f| (f.clone(), std::fs::metadata(f).and_then(|m| m.modified()).ok())).collect()
}

/// `vibc serve`.
pub fn serve(args: &ServeArgs) -> CliResult {
    // Nothing to serve or watch: the compiler's E0001 says so.
    if args.input.class_name().is_none() && !args.input.file.exists() {
        crate::render::diagnostics(&args.input.compile());
        return Err(CliError::reported(1));
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_io()
        .enable_time()
        .build()
        .map_err(|e| CliError::failed(format!("cannot start the server: {e}")))?;
    runtime.block_on(run(args))
}

async fn run(args: &ServeArgs) -> CliResult {
    let addr = SocketAddr::new(args.host, args.port);
    let listener = tokio::net::TcpListener::bind(addr).await.map_err(|e| {
        CliError::usage(format!("cannot listen on {addr}: {e} (choose another --port, or 0 for any free one)"))
    })?;
    let local = listener.local_addr().map_err(|e| CliError::failed(format!("cannot listen on {addr}: {e}")))?;
    if !args.host.is_loopback() {
        eprintln!(
            "warning: listening on {}: anyone who can reach this machine on port {} can run the model and read what it loads",
            args.host,
            local.port()
        );
    }
    let counters = Arc::new(Counters::default());
    let (input, start_counters) = (args.input.clone(), counters.clone());
    let started = tokio::task::spawn_blocking(move || worker::start(input, Vec::new(), start_counters))
        .await
        .map_err(|_| CliError::failed("the compiler stopped (this is a bug; please report it with the model)"))?;
    let mut current = Current { version: 1, worker: None, failure: None, set: Vec::new(), stamps: Vec::new() };
    match started {
        Ok(w) => {
            eprint!("{}", w.info.warnings);
            current.stamps = stamp(&w.info.files);
            current.worker = Some(Arc::new(w));
        }
        Err(f) => {
            eprint!("{}", f.text);
            eprintln!(
                "vibc: the model does not compile; the page shows why and offers to reload it when its files change"
            );
            current.stamps = stamp(&watched(&args.input, &f.files));
            current.failure = Some(f);
        }
    }
    let app = Arc::new(App {
        input: args.input.clone(),
        allowed: guard::Allowed::new(local, &args.allow_host),
        counters,
        current: RwLock::new(current),
        compiling: tokio::sync::Mutex::new(()),
    });
    let url = format!("http://{}/", guard::display_host(local));
    {
        use std::io::Write;
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "vibc serve: {url} (Ctrl-C to stop)");
        let _ = out.flush();
    }
    if args.open {
        if let Err(e) = std::process::Command::new("xdg-open").arg(&url).spawn() {
            eprintln!("warning: cannot open a browser (xdg-open: {e}); open {url} yourself");
        }
    }
    axum::serve(listener, router(app)).await.map_err(|e| CliError::failed(format!("the server stopped: {e}")))
}

/// The model's file itself is watched even when its compilation failed
/// before reading it.
fn watched(input: &Input, files: &[PathBuf]) -> Vec<PathBuf> {
    let mut all = files.to_vec();
    if input.class_name().is_none() && !all.contains(&input.file) {
        all.push(input.file.clone());
    }
    all
}

fn router(app: Arc<App>) -> Router {
    Router::new()
        .route("/", get(page::index))
        .route("/assets/{name}", get(page::asset))
        .route("/favicon.ico", get(|| async { StatusCode::NO_CONTENT }))
        .route("/api/model", get(model))
        .route("/api/status", get(status))
        .route("/api/stats", get(stats))
        .route("/api/reload", post(reload))
        .route("/api/compile", post(compile))
        .route("/api/simulate", post(simulate))
        .route("/api/modes", post(modes))
        .route("/api/freqresp", post(freqresp))
        .fallback(not_found)
        .layer(axum::middleware::from_fn_with_state(app.clone(), guard::check))
        .with_state(app)
}

async fn not_found() -> Response {
    reply(Err(ApiError::new(404, "E0601", "no such page or API endpoint")))
}

/// A reply as JSON with its status.
fn reply(r: Result<Value, ApiError>) -> Response {
    let (status, body) = match r {
        Ok(v) => (StatusCode::OK, v),
        Err(e) => (StatusCode::from_u16(e.status).unwrap_or(StatusCode::BAD_REQUEST), e.json()),
    };
    (status, [(header::CACHE_CONTROL, "no-store")], axum::Json(body)).into_response()
}

fn read<'a, T: serde::Deserialize<'a>>(body: &'a [u8]) -> Result<T, ApiError> {
    serde_json::from_slice(body).map_err(|e| {
        ApiError::new(400, "E0601", format!("the request is not valid JSON for this endpoint: {e}"))
            .hint("see docs/serve.md for the API")
    })
}

impl App {
    fn current(&self) -> std::sync::RwLockReadGuard<'_, Current> {
        self.current.read().unwrap_or_else(|p| p.into_inner())
    }

    fn worker(&self) -> Result<Arc<Worker>, ApiError> {
        let c = self.current();
        c.worker.clone().ok_or_else(|| {
            ApiError::new(409, "E0604", "the model does not compile")
                .hint("fix the errors shown, save the file and reload")
        })
    }

    /// Compiles again with `set` (the structural overrides), replacing
    /// the model if it compiles; otherwise the old model stays, and the
    /// failure is reported.
    async fn recompile(self: &Arc<App>, set: Vec<String>) -> Result<Value, ApiError> {
        let _one = self.compiling.lock().await;
        let (input, counters, set2) = (self.input.clone(), self.counters.clone(), set.clone());
        let started = tokio::task::spawn_blocking(move || worker::start(input, set2, counters))
            .await
            .map_err(|_| ApiError::new(500, "E0604", "the compiler stopped (this is a bug; please report it)"))?;
        {
            let mut c = self.current.write().unwrap_or_else(|p| p.into_inner());
            c.version += 1;
            match started {
                Ok(w) => {
                    c.stamps = stamp(&w.info.files);
                    c.worker = Some(Arc::new(w));
                    c.failure = None;
                    c.set = set;
                }
                Err(f) => {
                    c.stamps = stamp(&watched(&self.input, &f.files));
                    c.failure = Some(f);
                }
            }
        }
        Ok(self.model_view())
    }

    fn model_view(&self) -> Value {
        let c = self.current();
        let error = c.failure.as_ref().map(|f| json!({"text": f.text, "diagnostics": f.diagnostics}));
        json!({
            "version": c.version,
            "model": c.worker.as_ref().map(|w| &*w.info),
            "error": error,
        })
    }
}

async fn model(State(app): State<Arc<App>>) -> Response {
    reply(Ok(app.model_view()))
}

/// Has any file the model was compiled from changed since?
async fn status(State(app): State<Arc<App>>) -> Response {
    let c = app.current();
    let changed: Vec<String> = c
        .stamps
        .iter()
        .filter(|(f, t)| std::fs::metadata(f).and_then(|m| m.modified()).ok() != *t)
        .map(|(f, _)| f.display().to_string())
        .collect();
    reply(Ok(json!({"version": c.version, "changed": changed})))
}

async fn stats(State(app): State<Arc<App>>) -> Response {
    reply(Ok(app.counters.view()))
}

async fn reload(State(app): State<Arc<App>>) -> Response {
    let set = app.current().set.clone();
    reply(app.recompile(set).await)
}

/// `POST /api/compile {"set": {"n": 10}}`: compiles again with these
/// structural values (each `name=value`, as `--set` takes them).
async fn compile(State(app): State<Arc<App>>, body: Bytes) -> Response {
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct CompileRequest {
        set: worker::Values,
    }
    let r: CompileRequest = match read(&body) {
        Ok(r) => r,
        Err(e) => return reply(Err(e)),
    };
    let mut set = Vec::new();
    // A name, and a number, a Boolean or an enumeration literal (a dotted
    // name, `Mode.fast`): nothing else reaches the compiler.
    let dotted = |s: &str| {
        s.split('.').all(|p| {
            p.chars().next().is_some_and(|c| c.is_alphabetic() || c == '_')
                && p.chars().all(|c| c.is_alphanumeric() || c == '_')
        })
    };
    for (name, v) in &r.set {
        let value = match v {
            Value::Number(_) | Value::Bool(_) => v.to_string(),
            Value::String(s) if dotted(s) => s.clone(),
            _ => String::new(),
        };
        if value.is_empty() || !name.chars().all(|c| c.is_alphanumeric() || "._[]".contains(c)) {
            return reply(Err(ApiError::new(
                400,
                "E0308",
                format!("`{name}` = {v}: a structural value is a number, true/false or an enumeration literal"),
            )));
        }
        set.push(format!("{name}={value}"));
    }
    reply(app.recompile(set).await)
}

/// Cancels a request's run when its handler is dropped: the client went
/// away (hyper drops the handler's future), so nobody wants the answer.
struct CancelOnDrop(Option<CancelToken>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        if let Some(t) = self.0.take() {
            t.cancel();
        }
    }
}

/// The header a page sends its id in: its requests of one kind replace
/// each other.
const CLIENT: &str = "x-vibc-client";

async fn ask(app: &App, headers: &HeaderMap, request: Result<Request, ApiError>) -> Response {
    let worker = match (request, app.worker()) {
        (Ok(r), Ok(w)) => (r, w),
        (Err(e), _) | (_, Err(e)) => return reply(Err(e)),
    };
    let (request, worker) = worker;
    let token = CancelToken::new();
    let mut guard = CancelOnDrop(Some(token.clone()));
    let client = headers.get(CLIENT).and_then(|c| c.to_str().ok()).filter(|c| c.len() <= 64);
    let r = worker.ask(request, token, client).await;
    // Answered: nothing to cancel any more.
    guard.0 = None;
    reply(r)
}

async fn simulate(State(app): State<Arc<App>>, headers: HeaderMap, body: Bytes) -> Response {
    ask(&app, &headers, read(&body).map(Request::Simulate)).await
}

async fn modes(State(app): State<Arc<App>>, headers: HeaderMap, body: Bytes) -> Response {
    ask(&app, &headers, read(&body).map(Request::Modes)).await
}

async fn freqresp(State(app): State<Arc<App>>, headers: HeaderMap, body: Bytes) -> Response {
    ask(&app, &headers, read(&body).map(Request::Freqresp)).await
}
