//! The model's worker: one thread that compiles the model, then owns it
//! (the flat model, the reduced system and one lowered `Simulator`) and
//! carries out the page's requests one after another: simulations, modes,
//! frequency responses.
//!
//! In: the command line's `Input` and the structural overrides of the
//! page; [`Request`]s through a bounded queue. Out: a [`Reply`] per
//! request, JSON for the page, or an [`ApiError`].
//!
//! Must not: block the server's async threads (the server only queues and
//! awaits), queue without bound (a full queue is an error the page is
//! told about, E0603), or compute anything of the analyses itself (that is
//! the runtime's).

use super::info::{self, ModelInfo};
use crate::render;
use crate::Input;
use serde::Deserialize;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use vib_compiler::{FlatModel, SourceMap};
use vib_runtime::linear::{self, OperatingPoint};
use vib_runtime::parameters::{self, NotASetting, NotSettable, Setting};
use vib_runtime::{CancelToken, Experiment, Simulator};

/// How many requests may wait for the worker. A newer request of the same
/// kind cancels the older ones, which then leave the queue at once, so a
/// page that sends a request per slider movement never fills it; a burst
/// from elsewhere gets E0603 rather than unbounded memory.
pub const QUEUE_CAPACITY: usize = 8;

/// The most output points one simulation may return to the page.
pub const MAX_POINTS: f64 = 1e6;

/// The most values (points times variables) one reply may hold: 160 MB of
/// numbers, whatever a script asks for.
pub const MAX_VALUES: f64 = 2e7;

/// Counters the server reports at `/api/stats`, for its tests and for a
/// user who wonders what it is doing.
#[derive(Default, Debug)]
pub struct Counters {
    pub runs: AtomicUsize,
    pub superseded: AtomicUsize,
    pub busy: AtomicUsize,
    pub queued: AtomicUsize,
    pub max_queued: AtomicUsize,
}

impl Counters {
    pub fn view(&self) -> Value {
        let get = |a: &AtomicUsize| a.load(Ordering::Relaxed);
        json!({
            "runs": get(&self.runs),
            "superseded": get(&self.superseded),
            "busy": get(&self.busy),
            "queued": get(&self.queued),
            "max_queued": get(&self.max_queued),
            "queue_capacity": QUEUE_CAPACITY,
        })
    }
}

/// Why a request was not carried out: an HTTP status, a stable code (of
/// docs/language.md §10), the message, a hint, and the text as the command
/// line would print it.
#[derive(Debug, Clone)]
pub struct ApiError {
    pub status: u16,
    pub code: &'static str,
    pub message: String,
    pub hint: Option<String>,
}

impl ApiError {
    pub fn new(status: u16, code: &'static str, message: impl Into<String>) -> ApiError {
        ApiError { status, code, message: message.into(), hint: None }
    }

    pub fn hint(mut self, hint: impl Into<String>) -> ApiError {
        self.hint = Some(hint.into());
        self
    }

    /// The text the page shows: as `vibc` prints an error on the command line.
    pub fn text(&self) -> String {
        let mut t = format!("error[{}]: {}", self.code, self.message);
        if let Some(h) = &self.hint {
            t += &format!("\n  = help: {h}");
        }
        t
    }

    pub fn json(&self) -> Value {
        json!({"error": {"code": self.code, "message": self.message, "hint": self.hint, "text": self.text()}})
    }

    fn superseded() -> ApiError {
        ApiError::new(409, "E0602", "a newer request of the same kind replaced this one")
    }
}

/// The page's values for a request: parameters by name, start values as
/// `x.start`, numbers or (for Booleans) `true`/`false`.
pub type Values = BTreeMap<String, Value>;

/// `POST /api/simulate`.
#[derive(Deserialize, Debug, Default)]
#[serde(deny_unknown_fields)]
pub struct SimulateRequest {
    #[serde(default)]
    pub set: Values,
    pub stop_time: Option<f64>,
    pub interval: Option<f64>,
    /// The variables to return (default: the model's default plot).
    pub vars: Option<Vec<String>>,
}

/// `POST /api/modes`.
#[derive(Deserialize, Debug, Default)]
#[serde(deny_unknown_fields)]
pub struct ModesRequest {
    #[serde(default)]
    pub set: Values,
    /// `start` (default), `steady` or a time.
    pub at: Option<String>,
}

/// A parameter and the values it takes, for overlaid responses.
#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
pub struct Overlay {
    pub name: String,
    pub values: Vec<f64>,
}

/// `POST /api/freqresp`.
#[derive(Deserialize, Debug, Default)]
#[serde(deny_unknown_fields)]
pub struct FreqrespRequest {
    #[serde(default)]
    pub set: Values,
    pub input: String,
    pub output: String,
    pub from: Option<f64>,
    pub to: Option<f64>,
    pub points: Option<usize>,
    pub at: Option<String>,
    /// One curve per value of this parameter instead of one curve.
    pub overlay: Option<Overlay>,
}

#[derive(Debug)]
pub enum Request {
    Simulate(SimulateRequest),
    Modes(ModesRequest),
    Freqresp(FreqrespRequest),
}

impl Request {
    /// Requests of one kind replace each other: the page only wants the
    /// answer to its newest question.
    pub fn kind(&self) -> usize {
        match self {
            Request::Simulate(_) => 0,
            Request::Modes(_) => 1,
            Request::Freqresp(_) => 2,
        }
    }
}

pub type Reply = Result<Value, ApiError>;

struct Job {
    request: Request,
    cancel: CancelToken,
    reply: tokio::sync::oneshot::Sender<Reply>,
}

/// The requests waiting for the worker: at most [`QUEUE_CAPACITY`],
/// counted under the lock (so `/api/stats` reports the true high-water
/// mark). Closed when its [`Worker`] is dropped.
#[derive(Default)]
struct Queue {
    waiting: Mutex<(VecDeque<Job>, bool)>,
    ready: Condvar,
}

impl Queue {
    fn lock(&self) -> std::sync::MutexGuard<'_, (VecDeque<Job>, bool)> {
        self.waiting.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Queues `job` after answering the cancelled ones (a newer request
    /// replaced them); refuses it when the queue is still full, or closed.
    fn push(&self, job: Job, counters: &Counters) -> Result<(), ApiError> {
        let mut q = self.lock();
        if q.1 {
            return Err(stopped());
        }
        let (kept, dropped): (VecDeque<Job>, VecDeque<Job>) = q.0.drain(..).partition(|j| !j.cancel.is_cancelled());
        q.0 = kept;
        for j in dropped {
            counters.superseded.fetch_add(1, Ordering::Relaxed);
            let _ = j.reply.send(Err(ApiError::superseded()));
        }
        if q.0.len() >= QUEUE_CAPACITY {
            counters.busy.fetch_add(1, Ordering::Relaxed);
            return Err(ApiError::new(
                503,
                "E0603",
                format!("the model is busy: {QUEUE_CAPACITY} requests are waiting"),
            )
            .hint("wait for the running requests to finish, then try again"));
        }
        q.0.push_back(job);
        counters.queued.store(q.0.len(), Ordering::Relaxed);
        counters.max_queued.fetch_max(q.0.len(), Ordering::Relaxed);
        self.ready.notify_one();
        Ok(())
    }

    /// The next job, waiting for one; `None` once closed and empty.
    fn pop(&self, counters: &Counters) -> Option<Job> {
        let mut q = self.lock();
        loop {
            if let Some(j) = q.0.pop_front() {
                counters.queued.store(q.0.len(), Ordering::Relaxed);
                return Some(j);
            }
            if q.1 {
                return None;
            }
            q = self.ready.wait(q).unwrap_or_else(|p| p.into_inner());
        }
    }

    /// Takes no more requests; with `why`, those waiting are answered
    /// with it (without, they are still served).
    fn close(&self, why: Option<ApiError>) {
        let waiting: Vec<Job> = {
            let mut q = self.lock();
            q.1 = true;
            if why.is_some() {
                q.0.drain(..).collect()
            } else {
                Vec::new()
            }
        };
        self.ready.notify_all();
        for j in waiting {
            let _ = j.reply.send(Err(why.clone().unwrap_or_else(stopped)));
        }
    }
}

/// Why a request cannot be answered: the model's thread is gone (a bug
/// stopped it).
fn stopped() -> ApiError {
    ApiError::new(500, "E0603", "the model's thread stopped (this is a bug; please report it with the model)")
        .hint("reload the model to go on")
}

/// Closes the queue when the worker thread ends, however it ends: a
/// thread that panicked (a bug) must not leave requests waiting forever.
struct CloseOnExit(Arc<Queue>);

impl Drop for CloseOnExit {
    fn drop(&mut self) {
        self.0.close(Some(stopped()));
    }
}

/// A compiled model and the queue to its thread. Dropping it ends the
/// thread once the queued requests are answered.
pub struct Worker {
    jobs: Arc<Queue>,
    pub info: Arc<ModelInfo>,
    /// The newest request of each page and kind, cancelled by the next
    /// one; only requests in flight have an entry.
    latest: Mutex<std::collections::HashMap<Lane, (CancelToken, u64)>>,
    /// Numbers the requests, to tell a lane's requests apart.
    serial: std::sync::atomic::AtomicU64,
    counters: Arc<Counters>,
}

/// A compilation that did not give a model: the diagnostics, as text and
/// as data.
#[derive(Debug, Clone)]
pub struct CompileFailure {
    pub text: String,
    pub diagnostics: Vec<Value>,
    /// The files the compilation read, to watch for a fix.
    pub files: Vec<std::path::PathBuf>,
}

/// What a compilation gave: a worker, or why not.
pub type Started = Result<Worker, CompileFailure>;

/// Compiles `input` with the structural overrides `set` on a thread of its
/// own (with the compiler's stack), which then serves the requests.
/// Blocks until the compilation is done.
pub fn start(input: Input, set: Vec<String>, counters: Arc<Counters>) -> Started {
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<ModelInfo, CompileFailure>>();
    let jobs = Arc::new(Queue::default());
    let rx = jobs.clone();
    let thread_counters = counters.clone();
    let spawned =
        std::thread::Builder::new().name("vibc-model".into()).stack_size(crate::STACK_SIZE).spawn(move || {
            let _closing = CloseOnExit(rx.clone());
            vib_compiler::declare_stack(crate::STACK_SIZE);
            let (c, reduced) = input.compile_reduced_with(&set);
            let files = info::source_paths(&c.sources);
            let (Some(model), Some(sys), false) = (&c.model, reduced, c.has_errors()) else {
                let _ = ready_tx.send(Err(CompileFailure {
                    text: render::to_text(&c.sources, &c.diagnostics),
                    diagnostics: diagnostics_json(&c.sources, &c.diagnostics),
                    files,
                }));
                return;
            };
            let warnings = render::to_text(&c.sources, &c.diagnostics);
            let info = info::describe(model, &sys, &input, &set, warnings, files);
            let mut state = State { model, sim: Simulator::new(model, sys), sources: &c.sources };
            if ready_tx.send(Ok(info)).is_err() {
                return;
            }
            state.serve(rx, &thread_counters);
        });
    if let Err(e) = spawned {
        return Err(CompileFailure {
            text: format!("cannot start the model's thread: {e}"),
            diagnostics: vec![],
            files: vec![],
        });
    }
    match ready_rx.recv() {
        Ok(Ok(info)) => {
            Ok(Worker { jobs, info: Arc::new(info), latest: Mutex::default(), serial: Default::default(), counters })
        }
        Ok(Err(failure)) => Err(failure),
        Err(_) => Err(CompileFailure {
            text: "vibc: internal error while compiling (this is a bug; please report it with the model)".into(),
            diagnostics: vec![],
            files: vec![],
        }),
    }
}

/// The diagnostics as data: code, severity, message, hint and where.
fn diagnostics_json(sources: &SourceMap, diags: &[vib_compiler::Diagnostic]) -> Vec<Value> {
    diags
        .iter()
        .map(|d| {
            let at = d.labels.iter().find(|l| l.primary).map(|l| {
                let f = sources.get(l.span.file);
                let (line, column) = f.line_col(l.span.start);
                json!({"file": f.name, "line": line, "column": column})
            });
            json!({"severity": d.severity, "code": d.code, "message": d.message, "hint": d.hint, "at": at})
        })
        .collect()
}

/// A page's requests of one kind: the newest replaces the older ones.
type Lane = (String, usize);

impl Worker {
    /// Queues `request` and waits for its reply. `cancel` is the
    /// request's own token (the handler cancels it when the client goes
    /// away). A request from a page (`client`, the page's id) cancels the
    /// older request of the same kind from the same page: each page only
    /// wants the answer to its newest question. Requests without a client
    /// id (a script's) replace nothing.
    pub async fn ask(&self, request: Request, cancel: CancelToken, client: Option<&str>) -> Reply {
        let lane = client.map(|c| (c.to_string(), request.kind()));
        let serial = self.serial.fetch_add(1, Ordering::Relaxed);
        if let Some(lane) = &lane {
            let mut latest = self.latest.lock().unwrap_or_else(|p| p.into_inner());
            if let Some((old, _)) = latest.insert(lane.clone(), (cancel.clone(), serial)) {
                old.cancel();
            }
        }
        let reply = self.queue_and_wait(request, cancel).await;
        // Done: forget the lane unless a newer request took it meanwhile.
        if let Some(lane) = &lane {
            let mut latest = self.latest.lock().unwrap_or_else(|p| p.into_inner());
            if latest.get(lane).is_some_and(|(_, s)| *s == serial) {
                latest.remove(lane);
            }
        }
        reply
    }

    async fn queue_and_wait(&self, request: Request, cancel: CancelToken) -> Reply {
        let (reply, answer) = tokio::sync::oneshot::channel();
        self.jobs.push(Job { request, cancel, reply }, &self.counters)?;
        answer.await.unwrap_or_else(|_| Err(stopped()))
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        // The requests already queued are still answered.
        self.jobs.close(None);
    }
}

/// What the worker thread owns.
struct State<'m> {
    model: &'m FlatModel,
    sim: Simulator<'m>,
    sources: &'m SourceMap,
}

impl State<'_> {
    fn serve(&mut self, jobs: Arc<Queue>, counters: &Counters) {
        while let Some(job) = jobs.pop(counters) {
            let reply = if job.cancel.is_cancelled() {
                counters.superseded.fetch_add(1, Ordering::Relaxed);
                Err(ApiError::superseded())
            } else {
                let r = match &job.request {
                    Request::Simulate(r) => {
                        counters.runs.fetch_add(1, Ordering::Relaxed);
                        self.simulate(r, &job.cancel)
                    }
                    Request::Modes(r) => self.modes(r),
                    Request::Freqresp(r) => self.freqresp(r),
                };
                if job.cancel.is_cancelled() {
                    counters.superseded.fetch_add(1, Ordering::Relaxed);
                    Err(ApiError::superseded())
                } else {
                    r
                }
            };
            // The client may have gone: nobody to answer.
            let _ = job.reply.send(reply);
        }
    }

    /// The experiment with the page's values applied and checked.
    fn experiment(&self, set: &Values) -> Result<Experiment, ApiError> {
        let mut exp = Experiment::of(self.model);
        let mut settings = Vec::new();
        for (name, value) in set {
            let x = number(name, value)?;
            settings.push((self.setting(name, x)?, x));
        }
        let (p, s) = parameters::split(&settings);
        exp.parameters = p;
        exp.starts = s;
        Ok(exp)
    }

    /// `name` as a run-time setting of value `x`, checked as `vibc run
    /// --set` checks it.
    fn setting(&self, name: &str, x: f64) -> Result<Setting, ApiError> {
        let s = parameters::setting(self.model, self.sim.system(), name).map_err(|e| self.not_a_setting(name, e))?;
        if let Setting::Parameter(v) = s {
            for check in [parameters::check_value, parameters::check_bounds] {
                check(self.model, v, x).map_err(|e| {
                    ApiError::new(400, "E0308", e.to_string().trim_start_matches("E0308: ").to_string())
                })?;
            }
        }
        Ok(s)
    }

    fn not_a_setting(&self, name: &str, e: NotASetting) -> ApiError {
        match e {
            NotASetting::Parameter(NotSettable::Unknown) => {
                let names = self.model.variables.iter().filter(|v| !v.protected).map(|v| v.name.as_str());
                let mut err = ApiError::new(400, "E0203", format!("the model has no parameter `{name}`"));
                if let Some(b) = vib_compiler::diagnostic::did_you_mean(name, names) {
                    err = err.hint(format!("did you mean `{b}`?"));
                }
                err
            }
            NotASetting::Parameter(NotSettable::Structural) => {
                ApiError::new(409, "E0309", format!("`{name}` is a structural (or final) parameter"))
                    .hint("changing it recompiles the model: the page's gauge for it does that")
            }
            e => ApiError::new(400, "E0309", format!("`{name}` cannot be set: {e}")),
        }
    }

    fn simulate(&mut self, r: &SimulateRequest, cancel: &CancelToken) -> Reply {
        let mut exp = self.experiment(&r.set)?;
        if let Some(t) = r.stop_time {
            // The interval as `vibc run --stop-time` takes it.
            exp.stop = t;
            exp.interval = Experiment::default_interval(self.model, exp.start, exp.stop);
        }
        if let Some(dt) = r.interval {
            exp.interval = dt;
        }
        let points = (exp.stop - exp.start) / exp.interval;
        if !(exp.stop > exp.start && exp.interval > 0.0 && points.is_finite() && points <= MAX_POINTS) {
            return Err(ApiError::new(
                400,
                "E0308",
                format!(
                    "the stop time must be after the start time and give at most 10^6 points (t = {} to {}, interval {})",
                    exp.start, exp.stop, exp.interval
                ),
            ));
        }
        let vars = match &r.vars {
            Some(v) => v.clone(),
            None => info::default_plot(self.model, self.sim.system()),
        };
        for v in &vars {
            if !self.model.variables.iter().any(|x| &x.name == v) {
                let names = self.model.variables.iter().map(|x| x.name.as_str());
                let mut e = ApiError::new(400, "E0203", format!("the model has no variable `{v}`"));
                if let Some(b) = vib_compiler::diagnostic::did_you_mean(v, names) {
                    e = e.hint(format!("did you mean `{b}`?"));
                }
                return Err(e);
            }
        }
        if (points + 1.0) * vars.len() as f64 > MAX_VALUES {
            return Err(ApiError::new(
                400,
                "E0308",
                format!("{} variables at {} points are more than 2·10^7 values", vars.len(), points.round() + 1.0),
            )
            .hint("ask for fewer variables (`vars`) or a longer `interval`"));
        }
        exp.variables = Some(vars.clone());
        exp.cancel = Some(cancel.clone());
        let started = std::time::Instant::now();
        let (results, failure) = match self.sim.run(&exp, &mut |_| {}) {
            Ok(r) => (r, None),
            Err(f) => (f.partial, Some(f.error)),
        };
        if failure.as_ref().is_some_and(|e| e.is_interrupt()) {
            return Err(ApiError::superseded());
        }
        let results = results.select(&vars);
        let series: serde_json::Map<String, Value> = results
            .names
            .iter()
            .enumerate()
            .map(|(k, n)| (n.clone(), Value::from(results.rows().map(|row| finite(row[k])).collect::<Vec<_>>())))
            .collect();
        let error = failure.map(|e| {
            let text = render::to_text(self.sources, std::slice::from_ref(&*e.diagnostic));
            json!({"code": e.code(), "message": e.diagnostic.message, "time": e.time, "text": text})
        });
        Ok(json!({
            "time": results.times,
            "series": series,
            "error": error,
            "warnings": render::to_text(self.sources, &results.warnings),
            "events": results.events,
            "terminated": results.terminated.as_ref().map(|(t, m)| json!({"time": t, "message": m})),
            "steps": results.stats.steps,
            "elapsed_ms": started.elapsed().as_secs_f64() * 1e3,
        }))
    }

    /// The linearization for the analyses, or the error as the page shows it.
    fn linearize(
        &self,
        exp: &Experiment,
        io: (&[String], &[String]),
        at: Option<&str>,
    ) -> Result<linear::Linear, ApiError> {
        let at: OperatingPoint = at.unwrap_or("start").parse().map_err(|e: vib_runtime::Error| {
            ApiError::new(400, "E0309", format!("the operating point: {e}")).hint("`start`, `steady` or a time")
        })?;
        let options = linear::Options { input_values: Vec::new(), state_space: false };
        linear::linearize_reduced(self.model, std::borrow::Cow::Borrowed(self.sim.system()), io, at, exp, &options)
            .map_err(analysis_error)
    }

    fn modes(&self, r: &ModesRequest) -> Reply {
        let exp = self.experiment(&r.set)?;
        let lin = self.linearize(&exp, (&[], &[]), r.at.as_deref())?;
        let modes = vib_runtime::modal::modes_of(&lin, None, None).map_err(analysis_error)?;
        let modes: Vec<Value> = modes
            .iter()
            .map(|m| {
                json!({
                    "omega_n": m.omega_n, "freq_hz": m.freq_hz, "omega_d": m.omega_d, "zeta": m.zeta,
                    "kind": m.kind.name(), "eigenvalue": [m.eigenvalue.re, m.eigenvalue.im],
                    "shape": m.shape,
                })
            })
            .collect();
        Ok(json!({"states": lin.states, "time": lin.time, "modes": modes}))
    }

    fn freqresp(&self, r: &FreqrespRequest) -> Reply {
        let points = r.points.unwrap_or(400);
        if !(2..=100_000).contains(&points) {
            return Err(ApiError::new(400, "E0308", format!("points must be between 2 and 100000 (it is {points})")));
        }
        let cases: Vec<(Option<f64>, Values)> = match &r.overlay {
            None => vec![(None, r.set.clone())],
            Some(o) if o.values.is_empty() || o.values.len() > 20 => {
                return Err(ApiError::new(400, "E0308", "an overlay takes 1 to 20 values"));
            }
            Some(o) => o
                .values
                .iter()
                .map(|x| {
                    let mut set = r.set.clone();
                    set.insert(o.name.clone(), Value::from(*x));
                    (Some(*x), set)
                })
                .collect(),
        };
        let io = ([r.input.clone()], [r.output.clone()]);
        let mut curves = Vec::new();
        for (value, set) in cases {
            let exp = self.experiment(&set)?;
            let lin = self.linearize(&exp, (&io.0, &io.1), r.at.as_deref())?;
            let natural: Vec<f64> = vib_runtime::modal::modes_of(&lin, None, None)
                .map(|m| m.iter().map(|m| m.omega_n).filter(|w| *w > 0.0).collect())
                .unwrap_or_default();
            let lowest = natural.iter().cloned().fold(f64::INFINITY, f64::min);
            let highest = natural.iter().cloned().fold(0.0, f64::max);
            let (lo, hi) = if lowest.is_finite() { (lowest / 10.0, highest * 10.0) } else { (0.1, 100.0) };
            let (w0, w1) = (r.from.unwrap_or(lo), r.to.unwrap_or(hi));
            if !(w0 > 0.0 && w1 > w0 && w1.is_finite()) {
                return Err(ApiError::new(
                    400,
                    "E0308",
                    format!("the frequency range must be positive and increasing (got {w0} to {w1})"),
                ));
            }
            let omegas = linear::grid(w0, w1, points, true);
            let g = linear::frequency_response(&lin, 0, 0, &omegas);
            let peaks: Vec<Value> = linear::peaks(&lin, 0, 0, &omegas, &g)
                .iter()
                .map(|p| json!({"omega": p.omega, "magnitude": p.magnitude, "phase": p.phase}))
                .collect();
            let dc = linear::frequency_response(&lin, 0, 0, &[0.0]).first().map(|z| finite(z.norm()));
            curves.push(json!({
                "value": value,
                "omega": omegas,
                "magnitude": g.iter().map(|z| finite(z.norm())).collect::<Vec<_>>(),
                "phase": linear::unwrapped_phase(&g).into_iter().map(finite).collect::<Vec<_>>(),
                "peaks": peaks,
                "dc": dc,
                "omega_n": lowest.is_finite().then_some(lowest),
            }));
        }
        Ok(
            json!({"input": r.input, "output": r.output, "overlay": r.overlay.as_ref().map(|o| &o.name), "curves": curves}),
        )
    }
}

fn analysis_error(e: vib_runtime::Error) -> ApiError {
    match e {
        vib_runtime::Error::Name(e) => ApiError::new(400, "E0203", e.to_string()),
        vib_runtime::Error::Invalid(e) => ApiError::new(400, "E0308", e.to_string()),
        vib_runtime::Error::Run(e) | vib_runtime::Error::Simulation { error: e, .. } => {
            ApiError::new(422, e.code(), e.diagnostic.message.clone())
        }
        e => ApiError::new(422, "E0605", e.to_string()),
    }
}

/// A value as JSON: a number, or `null` for NaN and infinities (which JSON
/// has no numbers for; the page shows a gap).
fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// A page's value: a finite number, or a Boolean as 0 or 1.
fn number(name: &str, v: &Value) -> Result<f64, ApiError> {
    match v {
        Value::Bool(b) => Ok(f64::from(u8::from(*b))),
        Value::Number(n) => n.as_f64().filter(|x| x.is_finite()).ok_or_else(|| bad_value(name, v)),
        _ => Err(bad_value(name, v)),
    }
}

fn bad_value(name: &str, v: &Value) -> ApiError {
    ApiError::new(400, "E0308", format!("the value of `{name}` must be a finite number or true/false, not {v}"))
}
