//! The dashboard in a real browser: headless Chromium driven through chromedriver (W3C
//! WebDriver over HTTP) against `ttt serve` on 127.0.0.1 with a finished job on the committed
//! GADGET-4 fixture. It signs in, checks that the overview names the simulation and sums each
//! spec up, opens the job, checks that the tables and every figure rendered with every label
//! readable (at least [`MIN_LABEL_PX`] CSS px, measured on the job and compare pages), saves
//! screenshots, and checks that a wrong token is refused. `.ci/run` installs
//! the Debian packages `chromium` and `chromium-driver` this needs.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{Client, Server, data_dir, raw_request, token, wait_finished};
use serde_json::{Value, json};

const LABELS: [&str; 6] = ["z50", "z3", "z1.2", "z0.6", "z0.2", "z0"];
/// The demo's selections: Fig. 12 needs a further one.
const SPEC: &str = r#"{"haloes": {"softening": 0.011},
    "correlations": {"selections": [{"snapshot": "z1.2", "min_particles": 10}]}}"#;

/// chromedriver on a port of its own, killed on drop.
struct Driver {
    child: Child,
    url: String,
    agent: ureq::Agent,
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Driver {
    fn start() -> Self {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let child = Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| {
                panic!(
                    "chromedriver cannot start ({e}): install the Debian packages chromium and \
                     chromium-driver (.ci/run does)"
                )
            });
        let config = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_secs(60)))
            .build();
        let driver = Self {
            child,
            url: format!("http://127.0.0.1:{port}"),
            agent: ureq::Agent::new_with_config(config),
        };
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Ok(mut r) = driver.agent.get(format!("{}/status", driver.url)).call()
                && r.status() == 200
                && serde_json::from_str::<Value>(&r.body_mut().read_to_string().unwrap()).unwrap()["value"]
                    ["ready"]
                    == true
            {
                return driver;
            }
            assert!(
                Instant::now() < deadline,
                "chromedriver did not become ready"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let url = format!("{}{path}", self.url);
        let response = match (method, body) {
            ("GET", _) => self.agent.get(&url).call(),
            ("DELETE", _) => self.agent.delete(&url).call(),
            (_, body) => self
                .agent
                .post(&url)
                .header("Content-Type", "application/json")
                .send(body.unwrap_or_else(|| json!({})).to_string()),
        };
        let mut response = response.unwrap_or_else(|e| panic!("{method} {path}: {e}"));
        let status = response.status().as_u16();
        let value: Value =
            serde_json::from_str(&response.body_mut().read_to_string().unwrap()).unwrap();
        assert_eq!(status, 200, "{method} {path}: {value}");
        value["value"].clone()
    }

    fn session(&self) -> Session<'_> {
        let value = self.call(
            "POST",
            "/session",
            Some(json!({"capabilities": {"alwaysMatch": {
                "browserName": "chrome",
                "goog:chromeOptions": {
                    "binary": "/usr/bin/chromium",
                    "args": ["--headless=new", "--no-sandbox", "--disable-gpu",
                             "--disable-dev-shm-usage", "--window-size=1400,1800"]
                }
            }}})),
        );
        Session {
            driver: self,
            id: value["sessionId"].as_str().unwrap().to_string(),
        }
    }
}

/// One browser.
struct Session<'a> {
    driver: &'a Driver,
    id: String,
}

impl Drop for Session<'_> {
    fn drop(&mut self) {
        let _ = self
            .driver
            .agent
            .delete(format!("{}/session/{}", self.driver.url, self.id))
            .call();
    }
}

impl Session<'_> {
    fn call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        self.driver
            .call(method, &format!("/session/{}{path}", self.id), body)
    }

    fn open(&self, url: &str) {
        self.call("POST", "/url", Some(json!({"url": url})));
    }

    fn url(&self) -> String {
        self.call("GET", "/url", None).as_str().unwrap().to_string()
    }

    fn script(&self, script: &str) -> Value {
        self.call(
            "POST",
            "/execute/sync",
            Some(json!({"script": script, "args": []})),
        )
    }

    fn element(&self, css: &str) -> String {
        let found = self.call(
            "POST",
            "/element",
            Some(json!({"using": "css selector", "value": css})),
        );
        found
            .as_object()
            .and_then(|o| o.values().next())
            .and_then(Value::as_str)
            .unwrap_or_else(|| panic!("no element {css}"))
            .to_string()
    }

    fn type_into(&self, css: &str, text: &str) {
        let element = self.element(css);
        self.call(
            "POST",
            &format!("/element/{element}/value"),
            Some(json!({"text": text})),
        );
    }

    fn click(&self, css: &str) {
        let element = self.element(css);
        self.call("POST", &format!("/element/{element}/click"), None);
    }

    /// Runs `script` as an async WebDriver script: it ends by calling `done(value)`.
    fn script_async(&self, script: &str) -> Value {
        self.call(
            "POST",
            "/execute/async",
            Some(json!({
                "script": format!("const done = arguments[arguments.length - 1]; {script}"),
                "args": []
            })),
        )
    }

    /// For every figure image on the page, the smallest font size of any of its labels as
    /// the page shows it, in CSS px, and that label: the figure's SVG (same origin, the
    /// session cookie goes along) is parsed and put, hidden, at the image's rendered size,
    /// and each `<text>` measured as its computed font size times its scale on screen.
    fn label_sizes(&self) -> Vec<(String, f64, String)> {
        let found = self.script_async(
            "(async () => {
               const out = [];
               for (const img of document.querySelectorAll('figure img')) {
                 const svgText = await (await fetch(img.src)).text();
                 const svg = new DOMParser()
                   .parseFromString(svgText, 'image/svg+xml').documentElement;
                 const box = img.getBoundingClientRect();
                 const holder = document.createElement('div');
                 holder.style.position = 'absolute';
                 holder.style.left = '0';
                 holder.style.top = '0';
                 holder.style.visibility = 'hidden';
                 svg.setAttribute('width', box.width);
                 svg.setAttribute('height', box.height);
                 holder.appendChild(document.importNode(svg, true));
                 document.body.appendChild(holder);
                 let min = Infinity, label = '';
                 for (const t of holder.querySelectorAll('text')) {
                   if (t.textContent.trim() === '') continue;
                   const m = t.getScreenCTM();
                   const px = parseFloat(getComputedStyle(t).fontSize) * Math.hypot(m.a, m.b);
                   if (px < min) { min = px; label = t.textContent; }
                 }
                 holder.remove();
                 out.push([img.dataset.figure, min, label]);
               }
               done(out);
             })().catch(e => done([['error', 0, String(e)]]));",
        );
        found
            .as_array()
            .unwrap()
            .iter()
            .map(|f| {
                (
                    f[0].as_str().unwrap().to_string(),
                    f[1].as_f64().unwrap_or(0.0),
                    f[2].as_str().unwrap_or("").to_string(),
                )
            })
            .collect()
    }

    /// Waits until `script` returns true.
    fn wait_for(&self, script: &str, what: &str) {
        let deadline = Instant::now() + Duration::from_secs(30);
        while self.script(script) != true {
            assert!(Instant::now() < deadline, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Saves a PNG of the viewport and returns its size in bytes.
    fn screenshot(&self, path: &Path) -> usize {
        let data = self.call("GET", "/screenshot", None);
        let png = base64_decode(data.as_str().unwrap());
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "a PNG");
        std::fs::write(path, &png).unwrap();
        png.len()
    }
}

/// The smallest size a figure's label may show at, CSS px.
const MIN_LABEL_PX: f64 = 11.0;

/// Prints the smallest label of every figure on `page` and checks that none is too small to
/// read.
fn check_label_sizes(page: &str, sizes: &[(String, f64, String)], n_figures: usize) {
    assert_eq!(
        sizes.len(),
        n_figures,
        "{page}: every figure measured: {sizes:?}"
    );
    for (figure, px, label) in sizes {
        eprintln!("{page}: {figure}: smallest label {px:.1} px ({label:?})");
    }
    let (figure, px, label) = sizes.iter().min_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
    eprintln!("{page}: smallest label of all {px:.1} px in {figure}");
    assert!(
        *px >= MIN_LABEL_PX,
        "{page}: figure {figure} shows {label:?} at {px:.1} px, under {MIN_LABEL_PX} px"
    );
}

/// Standard base64 (what WebDriver screenshots are), decoded.
fn base64_decode(text: &str) -> Vec<u8> {
    let value = |c: u8| -> u32 {
        match c {
            b'A'..=b'Z' => u32::from(c - b'A'),
            b'a'..=b'z' => u32::from(c - b'a') + 26,
            b'0'..=b'9' => u32::from(c - b'0') + 52,
            b'+' => 62,
            b'/' => 63,
            _ => panic!("not base64: {c}"),
        }
    };
    let bytes: Vec<u8> = text.bytes().filter(|&c| c != b'=' && c != b'\n').collect();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let n = chunk
            .iter()
            .enumerate()
            .fold(0u32, |n, (i, &c)| n | (value(c) << (18 - 6 * i)));
        out.extend_from_slice(&n.to_be_bytes()[1..chunk.len()]);
    }
    out
}

#[test]
fn base64_decodes_what_it_should() {
    assert_eq!(base64_decode("TWFu"), b"Man");
    assert_eq!(base64_decode("TWE="), b"Ma");
    assert_eq!(base64_decode("TQ=="), b"M");
}

#[test]
fn the_dashboard_signs_in_and_shows_every_table_and_figure_in_chromium() {
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::new(&server);
    let sim = client.new_simulation(&alice, "tcdm-32");
    for (i, label) in LABELS.iter().enumerate() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/gadget4-tcdm-32/format1")
            .join(format!("snapshot_{i:03}"));
        let bytes = std::fs::read(path).unwrap();
        client
            .put(
                &format!("/v1/simulations/{sim}/snapshots/{label}"),
                &alice,
                &bytes,
            )
            .ok(201);
    }
    let spec: Value = serde_json::from_str(SPEC).unwrap();
    let job = client
        .post_json(
            "/v1/jobs",
            &alice,
            &json!({"simulation": sim, "spec": spec}),
        )
        .ok(202)["id"]
        .as_i64()
        .unwrap();
    // A second job of the same spec, to compare with.
    let other = client
        .post_json(
            "/v1/jobs",
            &alice,
            &json!({"simulation": sim, "spec": spec}),
        )
        .ok(202)["id"]
        .as_i64()
        .unwrap();
    let done = wait_finished(&client, &alice, job);
    assert_eq!(done["status"], "succeeded", "{done}");
    let done = wait_finished(&client, &alice, other);
    assert_eq!(done["status"], "succeeded", "{done}");
    let figures = client
        .get(&format!("/v1/jobs/{job}/figures"), Some(&alice))
        .ok(200);
    let figures: Vec<&str> = figures
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    assert_eq!(figures.len(), 13, "every figure of the paper: {figures:?}");
    let rows = client
        .get(&format!("/v1/jobs/{job}/tables/amplitude"), Some(&alice))
        .ok(200);
    let rows = rows.as_array().unwrap().len();

    let driver = Driver::start();
    let browser = driver.session();

    // Signed out, a job page sends the browser to the sign-in form.
    browser.open(&format!("{}/jobs/{job}", server.url));
    browser.wait_for(
        "return document.getElementById('sign-in') !== null",
        "sign-in",
    );
    assert_eq!(browser.url(), format!("{}/", server.url));

    // Sign in: the token goes in a form field; the address never carries it, and scripts
    // cannot read the session cookie.
    browser.type_into("#token", &alice);
    browser.click("#sign-in-button");
    browser.wait_for(
        "return document.getElementById('jobs') !== null",
        "the overview",
    );
    assert_eq!(browser.url(), format!("{}/", server.url));
    assert_eq!(browser.script("return document.cookie"), "");
    assert_eq!(
        browser.script(&format!(
            "return document.querySelector('tr[data-job=\"{job}\"] .status').textContent"
        )),
        "succeeded"
    );
    // The overview names the simulation and sums the spec up in a line, with the JSON a
    // click away.
    let row = |css: &str| {
        browser
            .script(&format!(
                "return document.querySelector('tr[data-job=\"{job}\"] {css}').textContent"
            ))
            .as_str()
            .unwrap()
            .to_string()
    };
    assert!(
        row("td:nth-child(3)").contains("tcdm-32"),
        "{}",
        row("td:nth-child(3)")
    );
    let summary = row("details.spec summary");
    for phrase in [
        "haloes: softening=0.011",
        "correlations: selections=(min_particles=10 snapshot=z1.2)",
    ] {
        assert!(summary.contains(phrase), "{phrase} in {summary}");
    }
    assert!(!summary.contains('{'), "{summary}");
    assert!(row("details.spec pre").contains("\"min_particles\": 10"));
    let shots = dir.path().join("screenshots");
    std::fs::create_dir_all(&shots).unwrap();
    browser.screenshot(&shots.join("overview.png"));

    // The job: Tables 1 and 2 with every row, and every figure loaded as a non-empty image
    // with every label at least MIN_LABEL_PX high.
    browser.open(&format!("{}/jobs/{job}", server.url));
    browser.wait_for(
        "return [...document.images].length > 0 && \
         [...document.images].every(i => i.complete)",
        "the figures to load",
    );
    let shown = browser.script(
        "return [...document.images].map(i => \
         [i.dataset.figure, i.naturalWidth, i.naturalHeight])",
    );
    let shown = shown.as_array().unwrap();
    let names: Vec<&str> = shown.iter().map(|f| f[0].as_str().unwrap()).collect();
    assert_eq!(names, figures, "one image per figure, in the paper's order");
    for f in shown {
        assert!(
            f[1].as_u64().unwrap() > 300 && f[2].as_u64().unwrap() > 200,
            "figure {} rendered empty: {f}",
            f[0]
        );
    }
    assert_eq!(
        browser.script("return document.querySelectorAll('#table-amplitude tbody tr').length"),
        json!(rows)
    );
    assert!(
        browser
            .script("return document.querySelectorAll('#table-angle tbody tr').length")
            .as_u64()
            .unwrap()
            > 0
    );
    check_label_sizes("job page", &browser.label_sizes(), figures.len());
    let size = browser.screenshot(&shots.join("job.png"));
    browser.script("document.querySelector('.figures').scrollIntoView(); return true");
    browser.screenshot(&shots.join("figures.png"));
    browser.script("document.getElementById('figure-eta').scrollIntoView(); return true");
    browser.screenshot(&shots.join("correlations.png"));

    // The compare page: both jobs on the same axes, every label as readable.
    browser.open(&format!("{}/compare?job={job}&job={other}", server.url));
    browser.wait_for(
        "return [...document.images].length > 0 && \
         [...document.images].every(i => i.complete && i.naturalWidth > 0)",
        "the compared figures to load",
    );
    check_label_sizes("compare page", &browser.label_sizes(), figures.len());
    browser.screenshot(&shots.join("compare.png"));
    eprintln!("screenshots in {} (job page {size} bytes)", shots.display());

    // Sign out, then a wrong token is refused and shows nothing.
    browser.click("form.who button");
    browser.wait_for(
        "return document.getElementById('sign-in') !== null",
        "signed out",
    );
    browser.type_into("#token", &format!("ttt_{}", "0".repeat(64)));
    browser.click("#sign-in-button");
    browser.wait_for(
        "return document.getElementById('sign-in-error') !== null",
        "the refusal",
    );
    assert!(
        browser
            .script("return document.getElementById('sign-in-error').textContent")
            .as_str()
            .unwrap()
            .contains("not accepted")
    );
    assert_eq!(
        browser.script("return document.getElementById('jobs')"),
        Value::Null
    );
    browser.open(&format!("{}/jobs/{job}", server.url));
    browser.wait_for(
        "return document.getElementById('sign-in') !== null",
        "sign-in again",
    );
    browser.screenshot(&shots.join("refused.png"));
    drop(browser);
    // To look at them: TTT_SCREENSHOT_DIR=/some/dir cargo test --release --test dashboard
    if let Some(keep) = std::env::var_os("TTT_SCREENSHOT_DIR") {
        for name in [
            "overview.png",
            "job.png",
            "figures.png",
            "correlations.png",
            "compare.png",
            "refused.png",
        ] {
            std::fs::copy(shots.join(name), Path::new(&keep).join(name)).unwrap();
        }
    }
    server.terminate();
}

/// The session cookie from a raw answer's `Set-Cookie`, if it sets one with a value.
fn session_cookie(raw: &str) -> Option<String> {
    raw.lines()
        .filter_map(|l| {
            l.strip_prefix("set-cookie: ")
                .or(l.strip_prefix("Set-Cookie: "))
        })
        .filter_map(|c| c.split(';').next())
        .find(|c| c.starts_with("ttt_session=") && c.len() > "ttt_session=".len())
        .map(str::to_string)
}

/// Sign-in and sign-out are the only writes without a token, so another site must not be
/// able to post them from a visitor's browser (which always sends `Origin` then).
#[test]
fn sign_in_and_sign_out_posted_from_another_site_are_refused() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let host = server.url.strip_prefix("http://").unwrap();
    let post = |path: &str, headers: &str, body: &str| {
        raw_request(
            &server.url,
            &format!(
                "POST {path} HTTP/1.1\r\nHost: {host}\r\n{headers}\
                 Content-Type: application/x-www-form-urlencoded\r\n\
                 Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
                body.len()
            ),
            None,
        )
    };
    let form = format!("token={alice}");
    let own = &server.url;

    for foreign in [
        "Origin: http://evil.example\r\n".to_string(),
        "Referer: http://evil.example/form.html\r\n".to_string(),
        // What a browser sends from a sandboxed frame or a page without a referrer.
        "Origin: null\r\n".to_string(),
        format!("Origin: http://evil.example\r\nReferer: {own}/\r\n"),
        // The same host on another port is another origin.
        {
            let (ip, port) = host.rsplit_once(':').unwrap();
            let other = port.parse::<u16>().unwrap().wrapping_add(1);
            format!("Origin: http://{ip}:{other}\r\n")
        },
    ] {
        let raw = post("/session", &foreign, &form);
        assert!(raw.starts_with("HTTP/1.1 403"), "{foreign}: {raw}");
        assert!(raw.contains(r#"id="sign-in""#), "the sign-in page: {raw}");
        assert!(raw.contains("refused"), "{raw}");
        assert_eq!(session_cookie(&raw), None, "{foreign}: {raw}");
    }

    // From the server's own page, or from a client that sends neither header: signed in.
    let mut cookie = None;
    for headers in [
        format!("Origin: {own}\r\n"),
        format!("Referer: {own}/\r\n"),
        String::new(),
    ] {
        let raw = post("/session", &headers, &form);
        assert!(raw.starts_with("HTTP/1.1 303"), "{headers}: {raw}");
        cookie = Some(session_cookie(&raw).expect("a session cookie"));
    }
    let cookie = cookie.unwrap();
    let overview = || {
        raw_request(
            &server.url,
            &format!(
                "GET / HTTP/1.1\r\nHost: {host}\r\nCookie: {cookie}\r\nConnection: close\r\n\r\n"
            ),
            None,
        )
    };
    assert!(overview().contains("signed in as"), "{}", overview());

    // Signing out from another site changes nothing; from the server's own page it does.
    let raw = post(
        "/session/end",
        &format!("Origin: http://evil.example\r\nCookie: {cookie}\r\n"),
        "",
    );
    assert!(raw.starts_with("HTTP/1.1 403"), "{raw}");
    assert!(overview().contains("signed in as"), "{}", overview());
    let raw = post(
        "/session/end",
        &format!("Origin: {own}\r\nCookie: {cookie}\r\n"),
        "",
    );
    assert!(raw.starts_with("HTTP/1.1 303"), "{raw}");
    assert!(overview().contains(r#"id="sign-in""#), "{}", overview());
    server.terminate();
}
