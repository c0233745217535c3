//! The dashboard `ttt serve` shows at `/`: sign in with an API token, then the owner's
//! simulations and jobs with live status, and per job Tables 1 and 2 in the paper's layout and
//! every figure the result can draw; several jobs' figures on the same axes at `/compare`.
//!
//! Pages are HTML rendered here; figures are `<img>`s of the figure routes (SVG drawn by
//! [`crate::figures`]), and one small script (`/assets/dashboard.js`) polls the jobs for live
//! progress. Nothing is fetched from outside the server (the Content-Security-Policy says
//! `'self'` only).
//!
//! Signing in trades the token for a random session secret in an HttpOnly, SameSite=Strict
//! cookie (only its SHA-256 is stored, beside the token it stands for): the token never
//! appears in a URL or in the page, and scripts cannot read the cookie. The cookie
//! authenticates reads only (see [`Caller`]). When the page came over HTTPS (`ttt serve`'s own
//! TLS, or a trusted proxy's `X-Forwarded-Proto: https`) the cookie is also `Secure`, so the
//! browser never sends it in clear.
//!
//! Signing in and out are the only writes without a token, so another site could post the
//! form on a visitor's behalf (signing the browser in as the attacker's token, or out).
//! [`same_origin`] refuses them: a browser always sends `Origin` on a cross-site form post,
//! so a request whose `Origin` (or, lacking it, `Referer`) is not this server gets 403.
//! Neither header is what a non-browser client (curl, a script) sends, and that is allowed:
//! no browser can be made to omit both on a cross-site post.

use std::fmt::Write as _;

use axum::Form;
use axum::extract::rejection::FormRejection;
use axum::extract::{Path, RawQuery, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde::Deserialize;
use serde_json::Value;
use ttt_core::analysis::AnalysisResult;

use super::AppState;
use super::auth::{self, Caller, SESSION_COOKIE, SESSION_SECONDS};
use super::client::Client;
use super::db;
use super::error::ApiError;
use super::jobs::{self, Job};
use super::results;
use super::routes::Route;

/// The dashboard's routes (pages, not API: they are not in the OpenAPI document).
pub const ROUTES: &[Route] = &[
    Route {
        method: "GET",
        path: "/",
        auth: false,
        handler: || get(index),
    },
    Route {
        method: "POST",
        path: "/session",
        auth: false,
        handler: || post(sign_in),
    },
    Route {
        method: "POST",
        path: "/session/end",
        auth: false,
        handler: || post(sign_out),
    },
    Route {
        method: "GET",
        path: "/jobs/{id}",
        auth: false,
        handler: || get(job_page),
    },
    Route {
        method: "GET",
        path: "/compare",
        auth: false,
        handler: || get(compare_page),
    },
    Route {
        method: "GET",
        path: "/assets/dashboard.css",
        auth: false,
        handler: || get(|| async { asset("text/css; charset=utf-8", CSS) }),
    },
    Route {
        method: "GET",
        path: "/assets/dashboard.js",
        auth: false,
        handler: || get(|| async { asset("text/javascript; charset=utf-8", SCRIPT) }),
    },
];

const CSS: &str = include_str!("dashboard/dashboard.css");
const SCRIPT: &str = include_str!("dashboard/dashboard.js");

fn asset(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

/// Text escaped for HTML content and attribute values (the figures' XML escaping serves).
fn esc(text: &str) -> String {
    crate::figures::escape(text)
}

/// A whole page: the layout, the security headers, and `body` inside `<main>`.
fn page(status: StatusCode, title: &str, caller: Option<&Caller>, body: &str) -> Response {
    let who = caller.map_or_else(String::new, |c| {
        format!(
            r#"<form class="who" method="post" action="/session/end"><span>signed in as <b>{}</b>{}</span> <button type="submit">Sign out</button></form>"#,
            esc(&c.name),
            if c.admin { " (admin)" } else { "" }
        )
    });
    let html = format!(
        r#"<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title} · tidal-torque</title>
<link rel="stylesheet" href="/assets/dashboard.css">
<script src="/assets/dashboard.js" defer></script>
</head>
<body>
<header><a class="home" href="/">tidal-torque</a> <span class="tag">linear tidal-torque theory on N-body simulations</span>{who}</header>
<main>
{body}
</main>
</body>
</html>
"#,
        title = esc(title),
    );
    let mut response = (status, html).into_response();
    let headers = response.headers_mut();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/html; charset=utf-8"),
    );
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(
            "default-src 'self'; img-src 'self'; style-src 'self'; script-src 'self'; \
             form-action 'self'; frame-ancestors 'none'; base-uri 'none'",
        ),
    );
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    // Not `no-referrer`: under it a browser sends `Origin: null` with the page's own form
    // posts, which [`same_origin`] must refuse. Other sites still get no referrer.
    headers.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("same-origin"),
    );
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    response
}

fn redirect(to: &str) -> Response {
    (StatusCode::SEE_OTHER, [(header::LOCATION, to.to_string())]).into_response()
}

fn sign_in_page(status: StatusCode, message: Option<&str>) -> Response {
    let message = message.map_or_else(String::new, |m| {
        format!(r#"<p class="error" id="sign-in-error">{}</p>"#, esc(m))
    });
    let body = format!(
        r#"<section class="sign-in">
<h1>Sign in</h1>
<p>Paste an API token (<code>ttt token create NAME</code> prints one). It is exchanged for a session cookie and never shown again or put in an address.</p>
{message}
<form method="post" action="/session" id="sign-in">
<label for="token">API token</label>
<input type="password" id="token" name="token" autocomplete="off" spellcheck="false" required placeholder="ttt_…">
<button type="submit" id="sign-in-button">Sign in</button>
</form>
</section>"#
    );
    page(status, "Sign in", None, &body)
}

/// The sign-in form's fields.
#[derive(Debug, Deserialize)]
pub struct SignIn {
    /// The API token.
    pub token: String,
}

/// `scheme://host[:port]` of an `Origin` or `Referer` value, lower case, without the scheme's
/// default port; `None` for anything else (`null`, another scheme, no host).
fn origin_of(url: &str) -> Option<(String, String)> {
    let (scheme, rest) = url.split_once("://")?;
    let scheme = scheme.to_ascii_lowercase();
    if scheme != "http" && scheme != "https" {
        return None;
    }
    let authority = rest.split(['/', '?', '#']).next()?;
    if authority.is_empty() || authority.contains('@') {
        return None;
    }
    Some((scheme.clone(), without_default_port(&scheme, authority)))
}

fn without_default_port(scheme: &str, authority: &str) -> String {
    let authority = authority.to_ascii_lowercase();
    let default = if scheme == "https" { ":443" } else { ":80" };
    match authority.strip_suffix(default) {
        Some(host) => host.to_string(),
        None => authority,
    }
}

/// Whether a sign-in or sign-out may proceed: its `Origin`, or without one its `Referer`, is
/// this server, i.e. `http://` or `https://` (behind a TLS proxy that keeps the `Host`) and
/// the request's own `Host`; with neither header it is not a browser's cross-site post, and
/// proceeds. `Err` says why not.
pub fn same_origin(headers: &HeaderMap, uri: &Uri) -> Result<(), String> {
    let (name, value) = match (headers.get(header::ORIGIN), headers.get(header::REFERER)) {
        (Some(origin), _) => ("Origin", origin),
        (None, Some(referer)) => ("Referer", referer),
        (None, None) => return Ok(()),
    };
    let value = value.to_str().unwrap_or("(not text)");
    let refused = || format!("it came from {value:?} ({name}), not from this server");
    let (scheme, authority) = origin_of(value).ok_or_else(refused)?;
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .or_else(|| uri.authority().map(axum::http::uri::Authority::as_str))
        .ok_or_else(refused)?;
    if without_default_port(&scheme, host) == authority {
        Ok(())
    } else {
        Err(refused())
    }
}

/// The sign-in page with a 403, for a post [`same_origin`] refused.
fn cross_site(why: &str) -> Response {
    sign_in_page(
        StatusCode::FORBIDDEN,
        Some(&format!(
            "That request was refused: {why}. Sign in on this page instead."
        )),
    )
}

/// `POST /session`: a valid token becomes a session cookie (303 to `/`); anything else is the
/// sign-in page again with a 401, or a 403 when the post came from another site.
pub async fn sign_in(
    State(state): State<AppState>,
    client: Client,
    headers: HeaderMap,
    uri: Uri,
    form: Result<Form<SignIn>, FormRejection>,
) -> Response {
    if let Err(why) = same_origin(&headers, &uri) {
        return cross_site(&why);
    }
    let form = match form {
        Ok(Form(form)) => form,
        Err(rejection) => return rejection.into_response(),
    };
    let caller = match auth::token_caller(&state, form.token.trim()).await {
        Ok(c) => c,
        Err(ApiError::Unauthorized(why)) => {
            return sign_in_page(
                StatusCode::UNAUTHORIZED,
                Some(&format!("That token was not accepted: {why}.")),
            );
        }
        Err(e) => return e.into_response(),
    };
    let made = async {
        let secret = auth::generate_token()?;
        let expires = db::now_ms() + SESSION_SECONDS * 1000;
        state
            .db
            .insert_session(&auth::hash_token(&secret), caller.id, expires)
            .await?;
        Ok::<_, anyhow::Error>(secret)
    };
    match made.await {
        Ok(secret) => {
            let cookie = format!(
                "{SESSION_COOKIE}={secret}; HttpOnly; SameSite=Strict; Path=/; Max-Age={SESSION_SECONDS}{}",
                secure(client)
            );
            let mut response = redirect("/");
            if let Ok(v) = HeaderValue::from_str(&cookie) {
                response.headers_mut().insert(header::SET_COOKIE, v);
            }
            response
        }
        Err(e) => ApiError::Internal(e).into_response(),
    }
}

/// `POST /session/end`: forgets the session and clears the cookie (403, changing nothing,
/// when the post came from another site).
pub async fn sign_out(
    State(state): State<AppState>,
    client: Client,
    headers: HeaderMap,
    uri: Uri,
) -> Response {
    if let Err(why) = same_origin(&headers, &uri) {
        return cross_site(&why);
    }
    if let Some(secret) = auth::session_secret(&headers)
        && let Err(e) = state.db.delete_session(&auth::hash_token(secret)).await
    {
        return ApiError::from(e).into_response();
    }
    let mut response = redirect("/");
    let cleared = format!(
        "{SESSION_COOKIE}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0{}",
        secure(client)
    );
    if let Ok(v) = HeaderValue::from_str(&cleared) {
        response.headers_mut().insert(header::SET_COOKIE, v);
    }
    response
}

/// The cookie attribute that keeps the browser from ever sending the session over plain
/// HTTP, for a page it got over HTTPS (ours or a trusted proxy's). A page served over plain
/// HTTP cannot set it: the browser would drop the cookie, and signing in would not work.
fn secure(client: Client) -> &'static str {
    if client.https { "; Secure" } else { "" }
}

/// The signed-in caller, or the response that sends the browser to sign in.
async fn signed_in(state: &AppState, headers: &HeaderMap) -> Result<Caller, Response> {
    match auth::session_caller(state, headers).await {
        Ok(Some(caller)) => Ok(caller),
        Ok(None) => Err(redirect("/")),
        Err(e) => Err(e.into_response()),
    }
}

fn not_found(caller: &Caller, what: &str) -> Response {
    let body = format!(
        r#"<h1>Not found</h1><p>{}</p><p><a href="/">Back to the overview</a></p>"#,
        esc(what)
    );
    page(StatusCode::NOT_FOUND, "Not found", Some(caller), &body)
}

/// The most characters of a spec summary shown in a table; the whole spec is one click away.
const SUMMARY_CHARS: usize = 140;

/// A job's spec in one line: "paper defaults" for `{}`, else one phrase per section set, as
/// `haloes: source=catalogue · stopping: rule=turnaround, rule=first_axis · shear_methods:
/// tophat`, a nested section in parentheses.
pub fn spec_summary(spec: &Value) -> String {
    match spec {
        Value::Object(sections) if sections.is_empty() => "paper defaults".into(),
        Value::Object(sections) => sections
            .iter()
            .map(|(key, value)| format!("{key}: {}", phrase(value)))
            .collect::<Vec<_>>()
            .join(" · "),
        other => phrase(other),
    }
}

/// One value of a spec as short `key=value` phrases.
fn phrase(value: &Value) -> String {
    match value {
        Value::Null => "none".into(),
        Value::String(s) => s.clone(),
        Value::Array(items) => items.iter().map(phrase).collect::<Vec<_>>().join(", "),
        Value::Object(fields) if fields.is_empty() => "defaults".into(),
        Value::Object(fields) => fields
            .iter()
            .map(|(key, v)| match v {
                Value::Object(_) | Value::Array(_) => format!("{key}=({})", phrase(v)),
                _ => format!("{key}={}", phrase(v)),
            })
            .collect::<Vec<_>>()
            .join(" "),
        other => other.to_string(),
    }
}

/// The spec as its summary (cut to [`SUMMARY_CHARS`]) that opens to the whole JSON.
fn spec_html(spec: &Value) -> String {
    let summary = spec_summary(spec);
    let shown: String = if summary.chars().count() > SUMMARY_CHARS {
        summary
            .chars()
            .take(SUMMARY_CHARS - 1)
            .chain(['…'])
            .collect()
    } else {
        summary
    };
    let json = serde_json::to_string_pretty(spec).unwrap_or_else(|_| spec.to_string());
    format!(
        r#"<details class="spec"><summary>{}</summary><pre>{}</pre></details>"#,
        esc(&shown),
        esc(&json)
    )
}

/// A simulation as its name and id, or its id alone when the name is not known here.
fn simulation_html(id: i64, name: Option<&str>) -> String {
    match name {
        Some(name) => format!(r#"{} <span class="note">#{id}</span>"#, esc(name)),
        None => format!("simulation {id}"),
    }
}

fn progress_cell(job: &Job) -> String {
    let fraction = job
        .fraction
        .unwrap_or(if job.status == "succeeded" { 1.0 } else { 0.0 });
    format!(
        r#"<td class="progress"><progress max="1" value="{fraction}"></progress> <span class="stage">{}</span></td>"#,
        esc(job.stage.as_deref().unwrap_or(""))
    )
}

/// `GET /`: the sign-in form, or the overview of the caller's simulations and jobs.
pub async fn index(State(state): State<AppState>, headers: HeaderMap) -> Response {
    let caller = match auth::session_caller(&state, &headers).await {
        Ok(Some(c)) => c,
        Ok(None) => return sign_in_page(StatusCode::OK, None),
        Err(e) => return e.into_response(),
    };
    match overview(&state, &caller).await {
        Ok(body) => page(StatusCode::OK, "Overview", Some(&caller), &body),
        Err(e) => e.into_response(),
    }
}

async fn overview(state: &AppState, caller: &Caller) -> Result<String, ApiError> {
    let simulations = state.db.list_simulations(caller.scope(), 0, 200).await?;
    let jobs = jobs::list_jobs(&state.db, caller.scope(), None, 0, 200).await?;
    let mut body = String::from("<h1>Simulations</h1>\n");
    if simulations.is_empty() {
        body.push_str(
            "<p>No simulations yet: create one with <code>POST /v1/simulations</code> or \
             <code>ttt remote simulations create</code>, then upload its snapshots.</p>\n",
        );
    } else {
        body.push_str(
            "<table class=\"list\" id=\"simulations\"><thead><tr><th>id</th><th>name</th><th>owner</th><th>created</th></tr></thead><tbody>\n",
        );
        for s in &simulations {
            let _ = writeln!(
                body,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                s.id,
                esc(&s.name),
                esc(&s.owner),
                db::rfc3339(s.created_at)
            );
        }
        body.push_str("</tbody></table>\n");
    }
    body.push_str("<h1>Jobs</h1>\n");
    if jobs.is_empty() {
        body.push_str("<p>No jobs yet: submit one with <code>POST /v1/jobs</code>.</p>\n");
        return Ok(body);
    }
    body.push_str(
        "<form method=\"get\" action=\"/compare\" id=\"compare-form\">\n<table class=\"list\" id=\"jobs\"><thead><tr><th>compare</th><th>job</th><th>simulation</th><th>status</th><th>progress</th><th>created</th><th>spec</th></tr></thead><tbody>\n",
    );
    for job in jobs.iter().rev() {
        let pick = if job.status == "succeeded" {
            format!(r#"<input type="checkbox" name="job" value="{}">"#, job.id)
        } else {
            String::new()
        };
        let _ = writeln!(
            body,
            r#"<tr data-job="{id}" data-status="{status}"><td>{pick}</td><td><a href="/jobs/{id}">job {id}</a></td><td>{sim}</td><td class="status status-{status}">{status}</td>{progress}<td>{created}</td><td class="spec">{spec}</td></tr>"#,
            id = job.id,
            status = esc(&job.status),
            sim = simulation_html(
                job.simulation,
                simulations
                    .iter()
                    .find(|s| s.id == job.simulation)
                    .map(|s| s.name.as_str()),
            ),
            progress = progress_cell(job),
            created = esc(&job.created_at),
            spec = spec_html(&job.spec),
        );
    }
    body.push_str(
        "</tbody></table>\n<p><button type=\"submit\">Compare the chosen jobs</button> (their figures on the same axes)</p>\n</form>\n",
    );
    Ok(body)
}

/// `GET /jobs/{id}`: one job: its status, and once it has succeeded Tables 1 and 2 and every
/// figure its result can draw.
pub async fn job_page(
    State(state): State<AppState>,
    headers: HeaderMap,
    Path(id): Path<i64>,
) -> Response {
    let caller = match signed_in(&state, &headers).await {
        Ok(c) => c,
        Err(r) => return r,
    };
    let job = match jobs::find_job(&state.db, caller.scope(), id).await {
        Ok(job) => job,
        Err(ApiError::NotFound(_)) => return not_found(&caller, &format!("There is no job {id}.")),
        Err(e) => return e.into_response(),
    };
    match job_body(&state, &caller, &job).await {
        Ok(body) => page(StatusCode::OK, &format!("Job {id}"), Some(&caller), &body),
        Err(e) => e.into_response(),
    }
}

async fn job_body(state: &AppState, caller: &Caller, job: &Job) -> Result<String, ApiError> {
    let id = job.id;
    let simulation = state
        .db
        .get_simulation(caller.scope(), job.simulation)
        .await?;
    let mut body = format!(
        r#"<h1>Job {id} <span class="status status-{status}" id="job-status" data-job="{id}" data-status="{status}">{status}</span></h1>
<table class="facts"><tbody>
<tr><th>simulation</th><td>{sim}</td></tr>
<tr><th>UWS phase</th><td>{phase}</td></tr>
<tr><th>progress</th>{progress}</tr>
<tr><th>attempts</th><td>{attempts}</td></tr>
<tr><th>spec</th><td>{spec}</td></tr>
<tr><th>created · started · finished</th><td>{created} · {started} · {finished}</td></tr>
"#,
        status = esc(&job.status),
        sim = simulation_html(job.simulation, simulation.as_ref().map(|s| s.name.as_str())),
        phase = esc(job.uws_phase),
        progress = progress_cell(job),
        attempts = job.attempts,
        spec = spec_html(&job.spec),
        created = esc(&job.created_at),
        started = esc(job.started_at.as_deref().unwrap_or("-")),
        finished = esc(job.finished_at.as_deref().unwrap_or("-")),
    );
    if let Some(error) = &job.error {
        let _ = writeln!(
            body,
            r#"<tr><th>error</th><td class="error">{}</td></tr>"#,
            esc(error)
        );
    }
    body.push_str("</tbody></table>\n");
    if job.status != "succeeded" {
        body.push_str(
            "<p>The tables and figures appear here once the job has succeeded (this page follows it).</p>\n",
        );
        return Ok(body);
    }
    let _ = writeln!(
        body,
        r#"<p class="links">JSON: <a href="/v1/jobs/{id}/result">result</a> · <a href="/v1/jobs/{id}/tables/amplitude">Table 1</a> · <a href="/v1/jobs/{id}/tables/angle">Table 2</a> · <a href="/v1/jobs/{id}/correlations">correlations</a> · <a href="/v1/jobs/{id}/haloes">haloes</a></p>"#
    );
    let text = results::document_text(state, caller, id).await?;
    let result: AnalysisResult = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("job {id}: stored result unreadable: {e}"))?;
    body.push_str(&tables_html(&result));
    let links = results::figure_links(state, caller, id).await?;
    body.push_str(&figures_html(&links, ""));
    Ok(body)
}

/// Tables 1 and 2 in the paper's layout.
fn tables_html(result: &AnalysisResult) -> String {
    let mut out = String::new();
    for table in crate::tables::paper_tables(result) {
        let _ = write!(
            out,
            r#"<h2>{} <span class="note">({} haloes)</span></h2>
<table class="paper" id="table-{}"><thead><tr><th>Comparison</th><th>method</th><th>z</th><th>stop</th><th>Fig.</th>"#,
            esc(table.title),
            result.haloes.len(),
            table.table
        );
        for heading in crate::tables::VALUE_HEADINGS {
            let _ = write!(out, "<th>{heading}</th>");
        }
        out.push_str("</tr></thead>\n<tbody>\n");
        for line in &table.lines {
            if line.starts_block {
                out.push_str("</tbody>\n<tbody>\n");
            }
            let _ = write!(
                out,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td>",
                esc(&line.comparison),
                esc(&line.method),
                esc(&line.z),
                esc(&line.stop),
                esc(&line.figure)
            );
            for v in line.values {
                let _ = write!(out, "<td class=\"num\">{:.*}</td>", table.digits, v);
            }
            out.push_str("</tr>\n");
        }
        out.push_str("</tbody></table>\n");
        for note in &table.notes {
            let _ = writeln!(out, "<p class=\"note\">{}</p>", esc(note));
        }
    }
    out
}

/// Every figure as an image of its SVG route (with `query` appended, for comparisons).
fn figures_html(links: &[results::FigureLink], query: &str) -> String {
    let mut out = String::from("<h2>Figures</h2>\n<div class=\"figures\">\n");
    for f in links {
        let _ = writeln!(
            out,
            r#"<figure id="figure-{name}"><a href="{href}{query}"><img src="{href}{query}" alt="{title}" data-figure="{name}"></a><figcaption><b>{paper}</b> {title} · <a href="{href}{query}" download="{name}.svg">SVG</a></figcaption></figure>"#,
            name = esc(f.name),
            href = esc(&f.href),
            query = esc(query),
            title = esc(f.title),
            paper = esc(f.paper),
        );
    }
    out.push_str("</div>\n");
    out
}

/// `GET /compare?job=1&job=2…`: the figures of several jobs on the same axes.
pub async fn compare_page(
    State(state): State<AppState>,
    headers: HeaderMap,
    RawQuery(query): RawQuery,
) -> Response {
    let caller = match signed_in(&state, &headers).await {
        Ok(c) => c,
        Err(r) => return r,
    };
    let ids: Vec<i64> = query
        .as_deref()
        .unwrap_or("")
        .split('&')
        .filter_map(|pair| pair.split_once('='))
        .filter(|(k, _)| *k == "job")
        .filter_map(|(_, v)| v.parse().ok())
        .collect();
    let Some((&first, others)) = ids.split_first() else {
        let body = "<h1>Compare jobs</h1><p>Choose two or more succeeded jobs on the <a href=\"/\">overview</a>.</p>";
        return page(StatusCode::OK, "Compare", Some(&caller), body);
    };
    let links = match results::figure_links(&state, &caller, first).await {
        Ok(l) => l,
        Err(ApiError::NotFound(_) | ApiError::Conflict(_)) => {
            return not_found(&caller, &format!("Job {first} has no result to compare."));
        }
        Err(e) => return e.into_response(),
    };
    // Only the figures every chosen job can draw.
    let mut common = links;
    for &other in others {
        match results::figure_links(&state, &caller, other).await {
            Ok(theirs) => common.retain(|f| theirs.iter().any(|t| t.name == f.name)),
            Err(ApiError::NotFound(_) | ApiError::Conflict(_)) => {
                return not_found(&caller, &format!("Job {other} has no result to compare."));
            }
            Err(e) => return e.into_response(),
        }
    }
    let list: Vec<String> = others.iter().map(i64::to_string).collect();
    let query = if list.is_empty() {
        String::new()
    } else {
        format!("?compare={}", list.join(","))
    };
    let names: Vec<String> = ids.iter().map(|i| format!("job {i}")).collect();
    let body = format!(
        "<h1>Compare {}</h1>\n<p>Each job in its own colour; the legend of each figure says which.</p>\n{}",
        esc(&names.join(", ")),
        figures_html(&common, &query)
    );
    page(StatusCode::OK, "Compare", Some(&caller), &body)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(host: Option<&str>, origin: Option<&str>, referer: Option<&str>) -> bool {
        let mut headers = HeaderMap::new();
        for (name, value) in [
            (header::HOST, host),
            (header::ORIGIN, origin),
            (header::REFERER, referer),
        ] {
            if let Some(v) = value {
                headers.insert(name, HeaderValue::from_str(v).unwrap());
            }
        }
        same_origin(&headers, &Uri::from_static("/session")).is_ok()
    }

    #[test]
    fn a_spec_sums_up_in_one_line_of_key_value_phrases() {
        assert_eq!(spec_summary(&serde_json::json!({})), "paper defaults");
        let spec = serde_json::json!({
            "haloes": {"source": "catalogue", "label": "fof"},
            "stopping": [{"rule": "turnaround"}, {"rule": "first_axis", "fraction": 0.5}],
            "shear_methods": ["tophat"],
            "cosmology": null,
            "correlations": {"selections": [{"snapshot": "z1.2"}]},
            "tophat": {}
        });
        assert_eq!(
            spec_summary(&spec),
            "correlations: selections=(snapshot=z1.2) · cosmology: none · \
             haloes: label=fof source=catalogue · shear_methods: tophat · \
             stopping: rule=turnaround, fraction=0.5 rule=first_axis · tophat: defaults"
        );
        // User text is escaped, and a long summary is cut with the whole JSON kept.
        let html = spec_html(&serde_json::json!({"haloes": {"label": "<b>&".repeat(60)}}));
        assert!(!html.contains("<b>&"), "{html}");
        assert!(html.contains("…</summary>"), "{html}");
        let (summary, json) = html.split_once("</summary>").unwrap();
        assert!(summary.chars().count() < 5 * SUMMARY_CHARS, "{summary}");
        assert_eq!(json.matches("&lt;b&gt;&amp;").count(), 60);
    }

    #[test]
    fn only_this_servers_own_pages_may_sign_in_and_out() {
        let host = Some("127.0.0.1:8080");
        assert!(check(host, Some("http://127.0.0.1:8080"), None));
        assert!(check(host, None, Some("http://127.0.0.1:8080/")));
        // Behind a TLS proxy that keeps the Host.
        assert!(check(
            Some("ttt.example"),
            Some("https://ttt.example"),
            None
        ));
        assert!(check(
            Some("ttt.example:443"),
            Some("https://ttt.example"),
            None
        ));
        assert!(check(
            Some("TTT.example"),
            Some("http://ttt.example:80"),
            None
        ));
        // Neither header: not a browser's cross-site post.
        assert!(check(host, None, None));

        assert!(!check(host, Some("http://evil.example"), None));
        assert!(!check(host, None, Some("http://evil.example/page")));
        // Origin wins over a Referer that would pass.
        assert!(!check(
            host,
            Some("http://evil.example"),
            Some("http://127.0.0.1:8080/")
        ));
        assert!(!check(host, Some("null"), None));
        assert!(!check(host, Some("http://127.0.0.1:8081"), None));
        assert!(!check(
            host,
            Some("http://127.0.0.1:8080.evil.example"),
            None
        ));
        assert!(!check(
            host,
            None,
            Some("http://127.0.0.1:8080@evil.example/")
        ));
        assert!(!check(host, Some("file://127.0.0.1:8080"), None));
        assert!(!check(None, Some("http://127.0.0.1:8080"), None));
    }
}
