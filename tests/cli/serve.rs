//! `vibc serve`'s HTTP/JSON API, driven as the page drives it: the model's
//! description, simulations checked against the closed form of the seed's
//! oscillator, the errors a bad request gets (bad JSON, unknown names,
//! values out of range, structural parameters, foreign hosts and
//! origins), a burst of requests against the bounded queue, a client that
//! goes away mid-run, and reloading a model whose file changed.
//!
//! In: `examples/seed_gauges.vib`, `examples/mass_chain.vib` and models
//! written into a temporary folder; the server on a free port. Out: one
//! test per behaviour; each starts its own server and stops it.
//!
//! Must not: depend on timing (every wait is a poll for a condition,
//! bounded only to fail instead of hanging), or on another test's server.

use super::root;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use vib_testkit::SingleDof;

/// A running `vibc serve`, stopped when dropped.
pub(super) struct Server {
    child: Child,
    pub url: String,
    /// `127.0.0.1:PORT`.
    pub addr: String,
}

impl Server {
    pub fn start(args: &[&str]) -> Server {
        Server::start_in(&root(), args)
    }

    pub fn start_in(dir: &std::path::Path, args: &[&str]) -> Server {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_vibc"));
        cmd.arg("serve").args(args).args(["--port", "0"]).current_dir(dir).env("NO_COLOR", "1");
        super::with_test_cache(&mut cmd);
        let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("start vibc serve");
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("stdout")).read_line(&mut line).expect("read the URL");
        let Some(url) = line.strip_prefix("vibc serve: ").and_then(|l| l.split_whitespace().next()) else {
            let mut err = String::new();
            let _ = child.stderr.take().expect("stderr").read_to_string(&mut err);
            panic!("vibc serve printed no URL: `{line}`\n{err}");
        };
        let addr = url.trim_start_matches("http://").trim_end_matches('/').to_string();
        Server { url: url.to_string(), addr, child }
    }

    fn agent() -> ureq::Agent {
        ureq::Agent::config_builder().http_status_as_error(false).build().into()
    }

    /// `GET path`: the status and the JSON reply.
    pub fn get(&self, path: &str) -> (u16, Value) {
        let mut r = Server::agent().get(format!("{}{}", self.url, path.trim_start_matches('/'))).call().expect("GET");
        let status = r.status().as_u16();
        (status, serde_json::from_str(&r.body_mut().read_to_string().expect("body")).expect("JSON"))
    }

    /// `POST path` with `body`: the status and the JSON reply.
    pub fn post(&self, path: &str, body: &str) -> (u16, Value) {
        let mut r = Server::agent()
            .post(format!("{}{}", self.url, path.trim_start_matches('/')))
            .header("Content-Type", "application/json")
            .send(body)
            .expect("POST");
        let status = r.status().as_u16();
        (status, serde_json::from_str(&r.body_mut().read_to_string().expect("body")).expect("JSON"))
    }

    /// A request written by hand (for headers a client library sets
    /// itself): the status line's code and the body.
    fn raw(&self, request: &str) -> (u16, String) {
        let mut s = std::net::TcpStream::connect(&self.addr).expect("connect");
        s.write_all(request.as_bytes()).expect("send");
        let mut reply = String::new();
        s.read_to_string(&mut reply).expect("read");
        let code = reply.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
        (code, reply.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default())
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Polls `f` until it returns something, for at most two minutes (a
/// bound that only turns a hang into a failure).
fn eventually<T>(what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(x) = f() {
            return x;
        }
        assert!(start.elapsed() < Duration::from_secs(120), "never happened: {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn column(reply: &Value, name: &str) -> Vec<f64> {
    reply["series"][name]
        .as_array()
        .unwrap_or_else(|| panic!("no series {name}: {reply}"))
        .iter()
        .map(|x| x.as_f64().expect("a number"))
        .collect()
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array().expect("an array").iter().map(|x| x.as_f64().expect("a number")).collect()
}

/// The seed's oscillator (m = 1, F0 = 10, ω = 2) with stiffness k,
/// damping c and initial conditions x0, v0, as `examples/seed_gauges.vib`.
fn seed(k: f64, c: f64, x0: f64, v0: f64) -> impl Fn(f64) -> f64 {
    SingleDof { m: 1.0, c, k }.harmonic_response(10.0, 2.0, x0, v0)
}

#[test]
fn the_model_description_lists_gauges_variables_and_the_mechanism() {
    let s = Server::start(&["examples/seed_gauges.vib"]);
    let (code, r) = s.get("/api/model");
    assert_eq!(code, 200, "{r}");
    let m = &r["model"];
    assert_eq!(m["name"], "SeedGauges");
    assert!(r["error"].is_null());
    let k = m["parameters"].as_array().unwrap().iter().find(|p| p["name"] == "k").expect("k is a gauge");
    assert_eq!((k["value"].as_f64(), k["min"].as_f64(), k["max"].as_f64()), (Some(16.0), Some(1.0), Some(100.0)));
    assert_eq!(k["unit"], "N/m");
    assert_eq!(k["structural"], false);
    // A parameter bound to another shows its binding.
    let c = m["parameters"].as_array().unwrap().iter().find(|p| p["name"] == "springDamper.c").expect("springDamper.c");
    assert_eq!(c["binding"], "k");
    let starts: Vec<&str> = m["starts"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["role"] == "initial")
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert!(starts.contains(&"mass.s.start") && starts.contains(&"mass.v.start"), "{starts:?}");
    assert_eq!(m["inputs"], json!(["force.f"]));
    assert_eq!(m["mechanism"]["kind"], "translational");
    let kinds: Vec<&str> =
        m["mechanism"]["parts"].as_array().unwrap().iter().map(|p| p["kind"].as_str().unwrap()).collect();
    assert!(kinds.contains(&"mass") && kinds.contains(&"fixed") && kinds.contains(&"spring"), "{kinds:?}");
    // The page itself and its assets come from the binary, and name
    // nothing on the network (no CDN: the page works offline).
    let (code, page) = s.raw(&format!("GET / HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n", s.addr));
    assert_eq!(code, 200);
    assert!(page.contains("/assets/app.js") && page.contains("/assets/plot.js"), "{page}");
    for asset in ["app.js", "plot.js", "style.css"] {
        let (code, body) =
            s.raw(&format!("GET /assets/{asset} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n", s.addr));
        assert_eq!(code, 200, "{asset}");
        assert!(body.len() > 500, "{asset}: {body}");
        // The SVG namespace is a name, not a download.
        let body = body.replace("http://www.w3.org/2000/svg", "");
        assert!(
            !body.contains("https://") && !body.contains("http://") && !body.contains("//cdn"),
            "{asset} names a URL"
        );
    }
    assert!(!page.contains("https://") && !page.contains("http://"), "the page names a URL");
}

#[test]
fn a_simulation_with_the_gauges_values_follows_the_closed_form() {
    let s = Server::start(&["examples/seed_gauges.vib"]);
    for (set, (k, c, x0, v0)) in [
        (json!({}), (16.0, 0.4, 0.5, 0.0)),
        (json!({"k": 25.0, "c": 1.5}), (25.0, 1.5, 0.5, 0.0)),
        (json!({"x0": -0.25, "mass.v.start": 1.0}), (16.0, 0.4, -0.25, 1.0)),
    ] {
        let body = json!({"set": set, "vars": ["mass.s"], "interval": 0.05, "stop_time": 10.0});
        let (code, r) = s.post("/api/simulate", &body.to_string());
        assert_eq!(code, 200, "{r}");
        assert!(r["error"].is_null(), "{r}");
        let (t, x) = (numbers(&r["time"]), column(&r, "mass.s"));
        assert_eq!(t.len(), 201);
        let exact = seed(k, c, x0, v0);
        let worst = t.iter().zip(&x).map(|(t, x)| (x - exact(*t)).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-5, "{set}: off the closed form by {worst}");
    }
    // A stop time without an interval keeps the model's `Interval` (0.01),
    // as `vibc run --stop-time` does.
    let body = json!({"vars": ["mass.s"], "stop_time": 2.0});
    let (code, r) = s.post("/api/simulate", &body.to_string());
    assert_eq!(code, 200, "{r}");
    let t = numbers(&r["time"]);
    assert_eq!(t.len(), 201, "t = 0, 0.01, …, 2");
    assert!((t[1] - 0.01).abs() < 1e-12 && t[200] == 2.0, "{:?}", &t[..3]);
}

#[test]
fn modes_and_frequency_response_follow_the_gauges() {
    let s = Server::start(&["examples/seed_gauges.vib"]);
    for (k, m) in [(16.0f64, 1.0f64), (36.0, 4.0)] {
        let (code, r) = s.post("/api/modes", &json!({"set": {"k": k, "m": m}}).to_string());
        assert_eq!(code, 200, "{r}");
        let wn = r["modes"][0]["omega_n"].as_f64().unwrap();
        assert!((wn - (k / m).sqrt()).abs() < 1e-9, "ω_n = {wn}");
        let zeta = r["modes"][0]["zeta"].as_f64().unwrap();
        assert!((zeta - 0.4 / (2.0 * (k * m).sqrt())).abs() < 1e-9, "ζ = {zeta}");
    }
    // |G(jω)| of x/F = 1/|k − mω² + jcω|, over the overlay of damping values.
    let body =
        json!({"input": "force.f", "output": "mass.s", "points": 50, "overlay": {"name": "c", "values": [0.4, 4.0]}});
    let (code, r) = s.post("/api/freqresp", &body.to_string());
    assert_eq!(code, 200, "{r}");
    let curves = r["curves"].as_array().unwrap();
    assert_eq!(curves.len(), 2);
    for curve in curves {
        let c = curve["value"].as_f64().unwrap();
        assert!((curve["dc"].as_f64().unwrap() - 1.0 / 16.0).abs() < 1e-12);
        for (w, g) in numbers(&curve["omega"]).iter().zip(numbers(&curve["magnitude"])) {
            let exact = 1.0 / ((16.0 - w * w).powi(2) + (c * w).powi(2)).sqrt();
            assert!((g - exact).abs() < 1e-9 * exact.max(1e-3), "c = {c}, ω = {w}: {g} against {exact}");
        }
    }
}

#[test]
fn bad_requests_get_a_code_a_message_and_a_hint() {
    let s = Server::start(&["examples/seed_gauges.vib"]);
    // 21 columns of 10^6 points: more than a reply may hold.
    let too_many = json!({"vars": vec!["mass.s"; 21], "stop_time": 1e5, "interval": 0.1}).to_string();
    let cases = [
        ("/api/simulate", "{not json", 400, "E0601"),
        ("/api/simulate", r#"{"sett": {}}"#, 400, "E0601"),
        ("/api/simulate", r#"{"set": {"kk": 2}}"#, 400, "E0203"),
        ("/api/simulate", r#"{"set": {"k": -3}}"#, 400, "E0308"),
        ("/api/simulate", r#"{"set": {"k": "stiff"}}"#, 400, "E0308"),
        ("/api/simulate", r#"{"set": {"mass.s": 1}}"#, 400, "E0309"),
        ("/api/simulate", r#"{"vars": ["mass.q"]}"#, 400, "E0203"),
        ("/api/simulate", r#"{"stop_time": -1}"#, 400, "E0308"),
        ("/api/simulate", r#"{"interval": 1e-9}"#, 400, "E0308"),
        ("/api/simulate", too_many.as_str(), 400, "E0308"),
        ("/api/modes", r#"{"at": "yesterday"}"#, 400, "E0309"),
        ("/api/freqresp", r#"{"input": "mass.s", "output": "mass.s"}"#, 400, "E0203"),
        ("/api/nothing", "{}", 404, "E0601"),
    ];
    for (path, body, status, code) in cases {
        let (got, r) = s.post(path, body);
        assert_eq!((got, r["error"]["code"].as_str()), (status, Some(code)), "{path} {body}: {r}");
        let text = r["error"]["text"].as_str().unwrap();
        assert!(text.starts_with(&format!("error[{code}]: ")), "{text}");
    }
    // A misspelt name is answered with the likely one.
    let (_, r) = s.post("/api/simulate", r#"{"set": {"springDamper.cc": 2}}"#);
    assert_eq!(r["error"]["hint"], "did you mean `springDamper.c`?", "{r}");
    // The server still answers a good request.
    let (code, r) = s.post("/api/simulate", r#"{"vars": ["mass.s"], "interval": 1}"#);
    assert_eq!(code, 200, "{r}");
}

#[test]
fn requests_for_another_host_or_from_another_origin_are_refused() {
    let s = Server::start(&["examples/seed_gauges.vib"]);
    let port = s.addr.rsplit(':').next().unwrap().to_string();
    let request = |host: &str, origin: Option<&str>| {
        let origin = origin.map(|o| format!("Origin: {o}\r\n")).unwrap_or_default();
        s.raw(&format!("GET /api/model HTTP/1.1\r\nHost: {host}\r\n{origin}Connection: close\r\n\r\n"))
    };
    let ok = format!("127.0.0.1:{port}");
    assert_eq!(request(&ok, None).0, 200);
    assert_eq!(request(&format!("localhost:{port}"), Some(&format!("http://localhost:{port}"))).0, 200);
    for (host, origin) in [
        ("attacker.example".to_string(), None),
        (format!("attacker.example:{port}"), None),
        (ok.clone(), Some("http://attacker.example".to_string())),
        (ok.clone(), Some(format!("https://127.0.0.1:{port}"))),
    ] {
        let (code, body) = request(&host, origin.as_deref());
        assert_eq!(code, 403, "{host} {origin:?}: {body}");
        assert!(body.contains("E0606"), "{body}");
    }
    // Without a Host header at all (HTTP/1.0 allows that): refused.
    let (code, _) = s.raw("GET /api/model HTTP/1.0\r\n\r\n");
    assert_eq!(code, 403);
}

#[test]
fn a_burst_of_requests_from_a_page_is_answered_and_the_newest_answer_is_right() {
    let s = Server::start(&["examples/seed_gauges.vib"]);
    let url = s.url.clone();
    let threads: Vec<_> = (0..64)
        .map(|i| {
            let url = url.clone();
            std::thread::spawn(move || {
                let body = json!({"set": {"k": 10.0 + i as f64}, "vars": ["mass.s"], "interval": 0.01});
                let r = Server::agent()
                    .post(format!("{url}api/simulate"))
                    .header("Content-Type", "application/json")
                    .header("X-Vibc-Client", "one-page")
                    .send(body.to_string())
                    .expect("POST");
                r.status().as_u16()
            })
        })
        .collect();
    let codes: Vec<u16> = threads.into_iter().map(|t| t.join().expect("a client thread")).collect();
    // Every request was answered: done, or replaced by a newer one of the
    // same page (which leaves the queue at once, so it never fills).
    assert!(codes.iter().all(|c| [200, 409].contains(c)), "{codes:?}");
    let (_, stats) = s.get("/api/stats");
    let capacity = stats["queue_capacity"].as_u64().unwrap();
    assert!(stats["max_queued"].as_u64().unwrap() <= capacity, "{stats}");
    assert_eq!(stats["queued"], 0, "{stats}");
    assert_eq!(stats["busy"], 0, "{stats}");
    assert!(stats["runs"].as_u64().unwrap() <= 64, "{stats}");
    // And the server still gives the right answer afterwards.
    let (code, r) = s.post("/api/simulate", r#"{"set": {"k": 49}, "vars": ["mass.s"], "interval": 0.5}"#);
    assert_eq!(code, 200, "{r}");
    let exact = seed(49.0, 0.4, 0.5, 0.0);
    for (t, x) in numbers(&r["time"]).iter().zip(column(&r, "mass.s")) {
        assert!((x - exact(*t)).abs() < 1e-5);
    }
}

#[test]
fn a_client_that_goes_away_mid_run_cancels_its_run() {
    let s = Server::start(&["examples/spring_pendulum.vib"]);
    // A run of 10^6 output points takes far longer than the test waits.
    {
        let _conn = long_run(&s, None);
        eventually("the run starts", || (s.get("/api/stats").1["runs"] == 1).then_some(()));
    } // the connection closes here
    eventually("the abandoned run is cancelled", || (s.get("/api/stats").1["superseded"] == 1).then_some(()));
    let (code, r) = s.post("/api/simulate", r#"{"vars": ["revolute.phi"], "interval": 1}"#);
    assert_eq!(code, 200, "{r}");
}

#[test]
fn a_structural_change_recompiles_and_a_changed_file_offers_a_reload() {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let model = dir.path().join("chain.vib");
    std::fs::copy(root().join("examples/mass_chain.vib"), &model).expect("copy");
    let s = Server::start_in(dir.path(), &["chain.vib"]);
    let (_, r) = s.get("/api/model");
    let n = r["model"]["parameters"].as_array().unwrap().iter().find(|p| p["name"] == "N").expect("N").clone();
    assert_eq!(n["structural"], true);
    // Setting N at run time is refused with the hint; compiling with it works.
    let (code, e) = s.post("/api/simulate", r#"{"set": {"N": 3}}"#);
    assert_eq!((code, e["error"]["code"].as_str()), (409, Some("E0309")), "{e}");
    let (code, r) = s.post("/api/compile", r#"{"set": {"N": 3}}"#);
    assert_eq!(code, 200, "{r}");
    assert_eq!(r["version"], 2);
    assert_eq!(r["model"]["set"], json!(["N=3"]));
    let masses = r["model"]["mechanism"]["parts"].as_array().unwrap().iter().filter(|p| p["kind"] == "mass").count();
    assert_eq!(masses, 3);
    assert_eq!(s.get("/api/status").1["changed"], json!([]));
    // The file changes: the status says so; a reload with an error keeps
    // the old model running and shows the error as the command line does.
    let text = std::fs::read_to_string(&model).unwrap();
    std::thread::sleep(Duration::from_millis(20)); // a later modification time
    std::fs::write(&model, text.replace("parameter Real k = 1000", "parameter Real k = 1000 +")).unwrap();
    eventually("the change is noticed", || (s.get("/api/status").1["changed"] != json!([])).then_some(()));
    let (code, r) = s.post("/api/reload", "{}");
    assert_eq!(code, 200, "{r}");
    let error = r["error"]["text"].as_str().expect("the compile error");
    assert!(error.contains("chain.vib:10:") && error.contains("error[E0"), "{error}");
    assert_eq!(r["model"]["set"], json!(["N=3"]), "the last good model stays");
    let (code, _) = s.post("/api/simulate", r#"{"interval": 1}"#);
    assert_eq!(code, 200);
    // Fixed, and reloaded: the new value is the gauge's, N still 3.
    std::fs::write(&model, text.replace("parameter Real k = 1000", "parameter Real k = 2500")).unwrap();
    let (code, r) = s.post("/api/reload", "{}");
    assert_eq!(code, 200, "{r}");
    assert!(r["error"].is_null(), "{r}");
    let k = r["model"]["parameters"].as_array().unwrap().iter().find(|p| p["name"] == "k").unwrap()["value"].as_f64();
    assert_eq!(k, Some(2500.0));
    assert_eq!(r["model"]["set"], json!(["N=3"]));
}

#[test]
fn a_model_that_does_not_compile_is_served_with_its_errors() {
    let dir = tempfile::tempdir().expect("a temporary folder");
    std::fs::write(dir.path().join("bad.vib"), "model Bad\n  Real x(start = 1);\nequation\n  der(x) = -y;\nend Bad;\n")
        .unwrap();
    let s = Server::start_in(dir.path(), &["bad.vib"]);
    let (code, r) = s.get("/api/model");
    assert_eq!(code, 200);
    assert!(r["model"].is_null());
    let text = r["error"]["text"].as_str().unwrap();
    assert!(text.contains("bad.vib:4:13") && text.contains("error[E0"), "{text}");
    let d = &r["error"]["diagnostics"][0];
    assert_eq!((d["at"]["line"].as_u64(), d["at"]["column"].as_u64()), (Some(4), Some(13)), "{d}");
    let (code, e) = s.post("/api/simulate", "{}");
    assert_eq!((code, e["error"]["code"].as_str()), (409, Some("E0604")));
}

/// The page in Debian's Chromium, driven by Playwright
/// (`tests/browser/page.py`): a gauge moved on the seed's k = 16 model
/// redraws the response of the closed form, an invalid value is refused,
/// the modes view shows ω_n, the normalized view peaks where 1/(2ζ) says,
/// the spring pendulum's body is drawn on its path, a structural gauge
/// recompiles the mass chain whose mode is drawn with the closed form's
/// shape, and an edited file is offered for reload. Screenshots of
/// every view go to `target/screenshots/`. Without Chromium (`make deps`
/// installs it) the test says it skipped; with `CI=true` it fails.
#[test]
fn the_page_in_a_browser_draws_what_the_closed_forms_say() {
    if !std::path::Path::new("/usr/bin/chromium").exists() {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true: /usr/bin/chromium is needed (make deps installs it)"
        );
        eprintln!("SKIPPED the_page_in_a_browser_draws_what_the_closed_forms_say: no /usr/bin/chromium (make deps installs it)");
        return;
    }
    let python = super::python_venv().join("bin/python");
    let seed = Server::start(&["examples/seed_gauges.vib"]);
    let pendulum = Server::start(&["examples/spring_pendulum.vib"]);
    let chain = Server::start(&["examples/mass_chain.vib"]);
    // A copy the script edits, to see the page offer a reload.
    let dir = tempfile::tempdir().expect("a temporary folder");
    let copy = dir.path().join("seed_gauges.vib");
    std::fs::copy(root().join("examples/seed_gauges.vib"), &copy).expect("copy");
    let reload = Server::start_in(dir.path(), &["seed_gauges.vib"]);
    let out = root().join("target/screenshots");
    std::fs::create_dir_all(&out).expect("target/screenshots");
    let run = Command::new(python)
        .arg(root().join("tests/browser/page.py"))
        .args([&seed.url, &pendulum.url, &chain.url, &reload.url])
        .arg(&copy)
        .arg(&out)
        .output()
        .expect("run tests/browser/page.py");
    let (stdout, stderr) = (String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr));
    eprintln!("{stdout}");
    assert!(run.status.success(), "the browser test failed:\n{stdout}\n{stderr}");
    for view in ["time", "invalid-value", "modes", "modes-chain", "frequency", "frequency-normalized", "animation"] {
        assert!(out.join(format!("{view}.png")).exists(), "no screenshot of {view}");
    }
}

/// A run of the spring pendulum to t = 10^5 (hours), posted by hand on a connection of its own (closed when the
/// returned stream is dropped); `client` is the page's id, if any.
fn long_run(s: &Server, client: Option<&str>) -> std::net::TcpStream {
    let body = json!({"vars": ["revolute.phi"], "stop_time": 1e5, "interval": 0.1}).to_string();
    let mut conn = std::net::TcpStream::connect(&s.addr).expect("connect");
    let client = client.map(|c| format!("X-Vibc-Client: {c}\r\n")).unwrap_or_default();
    let req = format!(
        "POST /api/simulate HTTP/1.1\r\nHost: {}\r\n{client}Content-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        s.addr,
        body.len()
    );
    conn.write_all(req.as_bytes()).expect("send");
    conn
}

#[test]
fn a_newer_request_of_a_page_replaces_its_running_one_and_a_full_queue_says_busy() {
    let s = Server::start(&["examples/spring_pendulum.vib"]);
    let mut first = long_run(&s, Some("page-a"));
    eventually("the long run starts", || (s.get("/api/stats").1["runs"] == 1).then_some(()));
    // A newer request of the same page replaces it.
    let mut newer = Server::agent()
        .post(format!("{}api/simulate", s.url))
        .header("Content-Type", "application/json")
        .header("X-Vibc-Client", "page-a")
        .send(r#"{"vars": ["revolute.phi"], "interval": 1}"#)
        .expect("POST");
    assert_eq!(newer.status().as_u16(), 200, "{}", newer.body_mut().read_to_string().unwrap());
    let mut reply = String::new();
    first.read_to_string(&mut reply).expect("the replaced run's reply");
    assert!(reply.starts_with("HTTP/1.1 409") && reply.contains("E0602"), "{reply}");
    // Scripts' requests (no page id) replace nothing: with one running and
    // the queue full, the next is refused as busy.
    let _running = long_run(&s, None);
    eventually("the second long run starts", || (s.get("/api/stats").1["runs"] == 3).then_some(()));
    let waiting: Vec<_> = (0..8).map(|_| long_run(&s, None)).collect();
    eventually("the queue fills", || (s.get("/api/stats").1["queued"] == 8).then_some(()));
    let (code, r) = s.post("/api/simulate", r#"{"interval": 1}"#);
    assert_eq!((code, r["error"]["code"].as_str()), (503, Some("E0603")), "{r}");
    assert_eq!(s.get("/api/stats").1["max_queued"], 8);
    drop(waiting);
}

#[test]
fn an_analysis_the_model_does_not_admit_says_why() {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let free = "model Free\n  Real x(start = 0, fixed = true);\n  Real v(start = 0, fixed = true);\n  parameter Real f = 1;\nequation\n  der(x) = v;\n  der(v) = f;\nend Free;\n";
    std::fs::write(dir.path().join("free.vib"), free).unwrap();
    let s = Server::start_in(dir.path(), &["free.vib"]);
    let (code, r) = s.post("/api/modes", r#"{"at": "steady"}"#);
    assert_eq!((code, r["error"]["code"].as_str()), (422, Some("E0605")), "{r}");
    assert!(r["error"]["message"].as_str().unwrap().contains("no equilibrium"), "{r}");
}

/// A class of MSL, named instead of a file: served, its parameters
/// grouped by component, and its run (with the reference's interval and
/// tolerance from the page's defaults) matches the Modelica Association's
/// reference result.
#[test]
fn an_msl_class_is_served_and_its_run_matches_the_reference() {
    use super::modelica::{compare, msl, read_reference, OSCILLATOR};
    let Some(msl) = msl() else { return };
    let s = Server::start(&[OSCILLATOR, "--lib", msl.to_str().unwrap()]);
    let (code, r) = s.get("/api/model");
    assert_eq!(code, 200, "{r}");
    let groups: std::collections::BTreeSet<&str> =
        r["model"]["parameters"].as_array().unwrap().iter().map(|p| p["group"].as_str().unwrap()).collect();
    assert!(groups.contains("mass1") && groups.contains("spring1") && groups.len() >= 4, "{groups:?}");
    let dir = msl.parent().unwrap().join("msl-reference/Modelica/Mechanics/Translational/Examples/Oscillator");
    let reference = read_reference(&dir, OSCILLATOR);
    let body = json!({"vars": reference.signals, "interval": reference.interval, "stop_time": reference.stop});
    let (code, run) = s.post("/api/simulate", &body.to_string());
    assert_eq!(code, 200, "{run}");
    let time = numbers(&run["time"]);
    for (k, name) in reference.signals.iter().enumerate() {
        compare(&reference, k, &time, &column(&run, name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

#[test]
fn serving_a_file_that_does_not_exist_fails_at_once() {
    let (code, _, err) = super::vibc(&["serve", "no/such/model.vib", "--port", "0"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("no/such/model.vib") && err.contains("E0001"), "{err}");
}

/// An enumeration parameter is a choice among its literals: listed with
/// them, and choosing one recompiles (the parameter computed from it
/// follows, and so does the run); a literal the type lacks is the
/// compiler's error, with the last good model kept.
#[test]
fn an_enumeration_parameter_is_a_choice_that_recompiles() {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let model = "model Choice\n  type Speed = enumeration(slow \"k = 1\", fast \"k = 10\");\n  parameter Speed speed = Speed.fast \"how fast x decays\";\n  parameter Real k = if speed == Speed.fast then 10 else 1;\n  Real x(start = 1, fixed = true);\nequation\n  der(x) = -k*x;\n  annotation(experiment(StopTime = 1));\nend Choice;\n";
    std::fs::write(dir.path().join("choice.vib"), model).unwrap();
    let s = Server::start_in(dir.path(), &["choice.vib"]);
    let speed = |r: &Value| {
        r["model"]["parameters"].as_array().unwrap().iter().find(|p| p["name"] == "speed").cloned().expect("speed")
    };
    let (_, r) = s.get("/api/model");
    let p = speed(&r);
    assert_eq!((p["type"].as_str(), p["enumeration"].as_str()), (Some("Enumeration"), Some("Choice.Speed")), "{p}");
    assert_eq!(p["literals"], json!(["slow", "fast"]));
    assert_eq!((p["value"].as_f64(), p["structural"].as_bool()), (Some(2.0), Some(true)));
    assert_eq!(p["doc"], "how fast x decays");
    let x_end = |s: &Server| {
        let (code, r) = s.post("/api/simulate", r#"{"vars": ["x"], "interval": 0.5}"#);
        assert_eq!(code, 200, "{r}");
        *column(&r, "x").last().unwrap()
    };
    // IDA at the default tolerances (rtol 1e-6, atol 1e-8).
    let near = |x: f64, exact: f64| (x - exact).abs() < 1e-5 * exact + 1e-7;
    assert!(near(x_end(&s), (-10.0f64).exp()));
    let (code, r) = s.post("/api/compile", r#"{"set": {"speed": "Choice.Speed.slow"}}"#);
    assert_eq!(code, 200, "{r}");
    assert!(r["error"].is_null(), "{r}");
    assert_eq!(speed(&r)["value"], 1.0);
    assert!(near(x_end(&s), (-1.0f64).exp()));
    let (_, r) = s.post("/api/compile", r#"{"set": {"speed": "Choice.Speed.medium"}}"#);
    assert!(r["error"]["text"].as_str().unwrap().contains("E0202"), "{r}");
    assert_eq!(speed(&r)["value"], 1.0, "the last good model stays");
    let (code, r) = s.post("/api/compile", r#"{"set": {"speed": "slow; x = 2"}}"#);
    assert_eq!((code, r["error"]["code"].as_str()), (400, Some("E0308")), "{r}");
}

#[test]
fn listening_beyond_loopback_warns() {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_vibc"));
    cmd.args(["serve", "examples/seed_gauges.vib", "--host", "0.0.0.0", "--port", "0"]).current_dir(root());
    super::with_test_cache(&mut cmd);
    let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("start vibc serve");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("stdout")).read_line(&mut line).expect("read the URL");
    assert!(line.starts_with("vibc serve: http://0.0.0.0:"), "{line}");
    let _ = child.kill();
    let mut err = String::new();
    let _ = child.stderr.take().expect("stderr").read_to_string(&mut err);
    let _ = child.wait();
    assert!(
        err.contains("warning: listening on 0.0.0.0") && err.contains("anyone who can reach this machine"),
        "{err}"
    );
}
