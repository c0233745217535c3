//! What keeps slow or greedy clients from blocking everyone else.
//!
//! - Every route belongs to a [`RouteClass`] with a concurrency limit of its own, so that
//!   stalled sign-ins or uploads can fill their own class but never take the permits health
//!   checks, metrics and reads need.
//! - A JSON or form body must arrive whole within [`BODY_READ_DEADLINE`]; an upload may go at
//!   most `--upload-idle-timeout` without a byte. Either ends in 408 and a closed connection
//!   ([`body_deadline`]).
//! - One token has at most `--max-uploads-per-token` uploads in progress ([`UploadSlots`]);
//!   more get 429 with `Retry-After`.
//!
//! The request headers have their own timeout, in the connection itself, and so has a TLS
//! handshake (see [`super::server`]).

use std::collections::HashMap;
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::{Body, Bytes};
use axum::extract::{Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::Response;
use http_body::{Frame, SizeHint};

use super::error::{self, ApiError};
use super::routes::Route;

/// How long a JSON or form body may take to arrive, from when its handler starts: such
/// bodies are at most 1 MiB, seconds even on a slow link, while a client that declares a
/// length and sends nothing would otherwise hold its permit until the 30 s request timeout.
pub const BODY_READ_DEADLINE: Duration = Duration::from_secs(10);
/// How long a client may take to send a request's headers (and how long a kept-alive
/// connection may sit idle before its next request): a few hundred bytes need no more, and a
/// connection that sends them a byte at a time costs a socket for no longer than this.
pub const HEADER_READ_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a TLS handshake may take, from the accept (`ttt serve --tls-cert`): two round
/// trips and a few kilobytes, so as long as the request headers get; a client that stalls in
/// it is dropped then rather than holding its socket and task.
pub const TLS_HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);
/// The default of `--upload-idle-timeout`: a minute without a byte is a client that is gone,
/// and a real transfer that stalls that long is better retried (`ttt remote upload` skips
/// what is stored already).
pub const DEFAULT_UPLOAD_IDLE_TIMEOUT: Duration = Duration::from_secs(60);
/// The default of `--max-uploads-per-token`: enough to send the parts of a split snapshot in
/// parallel, too few for one token to take every upload permit.
pub const DEFAULT_MAX_UPLOADS_PER_TOKEN: usize = 8;
/// The `Retry-After` of a 429: an upload slot frees when one of the token's own uploads ends.
pub const UPLOAD_RETRY_AFTER_SECS: u64 = 5;

/// Probes (`/healthz`, `/readyz`, `/metrics`, `/openapi.json`) at once: each answers from
/// memory or one `SELECT`, so this is far more than any monitor sends; it only bounds a flood.
pub const PROBE_CONCURRENCY: usize = 32;
/// Reads (`GET` of the API and the dashboard) at once: each holds a database connection for a
/// query or renders a figure; the limit the whole service had before it was split by class.
pub const READ_CONCURRENCY: usize = 256;
/// Authenticated writes with a JSON body (create, submit, cancel, delete) at once: only token
/// holders get here, and a stalled body holds its permit for at most [`BODY_READ_DEADLINE`].
pub const WRITE_CONCURRENCY: usize = 64;
/// Sign-ins and sign-outs at once: the only writes anyone may send without a token, so the
/// class anyone can fill; people sign in rarely, and a full class delays only other sign-ins.
pub const SIGN_IN_CONCURRENCY: usize = 32;
/// Uploads at once, over all tokens: each holds a staged file and a blocking writer thread
/// (the runtime's blocking pool has 512), and they share one disk, which a few dozen
/// transfers saturate already.
pub const UPLOAD_CONCURRENCY: usize = 64;

/// Which concurrency limit a route's requests count against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RouteClass {
    /// Liveness, readiness, metrics and the API document.
    Probe,
    /// `GET` routes of the API and the dashboard.
    Read,
    /// Authenticated routes that change state, with a JSON body or none.
    Write,
    /// The dashboard's sign-in and sign-out: unauthenticated form posts.
    SignIn,
    /// `PUT` uploads: a streamed file body.
    Upload,
}

impl RouteClass {
    /// Every class.
    pub const ALL: [Self; 5] = [
        Self::Probe,
        Self::Read,
        Self::Write,
        Self::SignIn,
        Self::Upload,
    ];

    /// The class of a route.
    pub fn of(route: &Route) -> Self {
        match (route.method, route.path) {
            ("PUT", _) => Self::Upload,
            (_, "/healthz" | "/readyz" | "/metrics" | "/openapi.json") => Self::Probe,
            ("GET" | "HEAD", _) => Self::Read,
            _ if route.auth => Self::Write,
            _ => Self::SignIn,
        }
    }

    /// Whether the class's handlers read a request body (and so need a deadline on it).
    pub fn reads_body(self) -> bool {
        matches!(self, Self::Write | Self::SignIn | Self::Upload)
    }

    /// Requests of the class handled at once; further ones wait.
    pub fn concurrency(self) -> usize {
        match self {
            Self::Probe => PROBE_CONCURRENCY,
            Self::Read => READ_CONCURRENCY,
            Self::Write => WRITE_CONCURRENCY,
            Self::SignIn => SIGN_IN_CONCURRENCY,
            Self::Upload => UPLOAD_CONCURRENCY,
        }
    }
}

/// How long a request body may take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BodyTime {
    /// The whole body within this long.
    Deadline(Duration),
    /// Never this long without a byte (while the handler is waiting for one).
    Idle(Duration),
}

/// Middleware: the request body under `limit`. A body that misses it fails the handler's read,
/// and the answer is then 408 with `Connection: close` (the rest of the body is never read),
/// whatever the handler made of the failed read.
pub async fn body_deadline(
    State(limit): State<BodyTime>,
    request: Request,
    next: Next,
) -> Response {
    let expired = Arc::new(AtomicBool::new(false));
    let request = request.map(|body| Body::new(TimedBody::new(body, limit, expired.clone())));
    let response = next.run(request).await;
    if !expired.load(Ordering::Relaxed) {
        return response;
    }
    let detail = match limit {
        BodyTime::Deadline(d) => format!(
            "the request body did not arrive within {} s",
            d.as_secs_f64()
        ),
        BodyTime::Idle(d) => format!(
            "the upload received nothing for {} s and was abandoned",
            d.as_secs_f64()
        ),
    };
    let mut response = error::problem(StatusCode::REQUEST_TIMEOUT, &detail);
    response
        .headers_mut()
        .insert(header::CONNECTION, HeaderValue::from_static("close"));
    response
}

/// The error a [`TimedBody`] ends with.
#[derive(Debug, thiserror::Error)]
#[error("the request body timed out")]
struct BodyTimedOut;

/// A request body that fails once its [`BodyTime`] is exceeded.
struct TimedBody {
    inner: Body,
    limit: BodyTime,
    sleep: Pin<Box<tokio::time::Sleep>>,
    /// The previous poll found no frame: the idle clock is running.
    waiting: bool,
    /// Ended (by the inner body or by the timeout).
    done: bool,
    expired: Arc<AtomicBool>,
}

impl TimedBody {
    fn new(inner: Body, limit: BodyTime, expired: Arc<AtomicBool>) -> Self {
        let d = match limit {
            BodyTime::Deadline(d) | BodyTime::Idle(d) => d,
        };
        Self {
            inner,
            limit,
            sleep: Box::pin(tokio::time::sleep(d)),
            waiting: false,
            done: false,
            expired,
        }
    }

    fn time_out(&mut self) -> Poll<Option<Result<Frame<Bytes>, axum::BoxError>>> {
        self.done = true;
        self.expired.store(true, Ordering::Relaxed);
        Poll::Ready(Some(Err(BodyTimedOut.into())))
    }
}

impl http_body::Body for TimedBody {
    type Data = Bytes;
    type Error = axum::BoxError;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Self::Error>>> {
        let this = self.get_mut();
        if this.done {
            return Poll::Ready(None);
        }
        match this.limit {
            BodyTime::Deadline(_) => {
                // Checked first, so a body trickling in forever still ends at the deadline.
                if this.sleep.as_mut().poll(cx).is_ready() {
                    return this.time_out();
                }
            }
            BodyTime::Idle(d) => {
                // The clock runs only while the handler waits for the client, not while the
                // handler itself is busy (a slow disk) between two reads.
                if !this.waiting {
                    this.sleep.as_mut().reset(tokio::time::Instant::now() + d);
                }
            }
        }
        match Pin::new(&mut this.inner).poll_frame(cx) {
            Poll::Ready(frame) => {
                this.waiting = false;
                this.done = frame.is_none();
                Poll::Ready(frame.map(|f| f.map_err(Into::into)))
            }
            Poll::Pending => {
                this.waiting = true;
                if matches!(this.limit, BodyTime::Idle(_))
                    && this.sleep.as_mut().poll(cx).is_ready()
                {
                    return this.time_out();
                }
                Poll::Pending
            }
        }
    }

    fn is_end_stream(&self) -> bool {
        self.done || self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

/// Uploads in progress per token, against `--max-uploads-per-token`.
#[derive(Debug, Default)]
pub struct UploadSlots {
    in_progress: Mutex<HashMap<i64, usize>>,
}

/// One token's upload in progress; the slot frees when this is dropped (the request ended,
/// however it ended).
#[derive(Debug)]
pub struct UploadSlot {
    slots: Arc<UploadSlots>,
    token: i64,
}

impl UploadSlots {
    /// A slot for an upload by `token`, or 429 when it has `max` in progress already.
    ///
    /// # Errors
    /// [`ApiError::TooManyRequests`] as above.
    pub fn acquire(self: &Arc<Self>, token: i64, max: usize) -> Result<UploadSlot, ApiError> {
        let mut in_progress = self
            .in_progress
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let n = in_progress.entry(token).or_insert(0);
        if *n >= max {
            return Err(ApiError::TooManyRequests {
                detail: format!(
                    "this token has {max} uploads in progress already, the most it may have \
                     (--max-uploads-per-token); retry when one has finished"
                ),
                retry_after_secs: UPLOAD_RETRY_AFTER_SECS,
            });
        }
        *n += 1;
        Ok(UploadSlot {
            slots: self.clone(),
            token,
        })
    }

    /// Uploads of `token` in progress.
    pub fn count(&self, token: i64) -> usize {
        self.in_progress
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .get(&token)
            .copied()
            .unwrap_or(0)
    }
}

impl Drop for UploadSlot {
    fn drop(&mut self) {
        let mut in_progress = self
            .slots
            .in_progress
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(n) = in_progress.get_mut(&self.token) {
            *n -= 1;
            if *n == 0 {
                in_progress.remove(&self.token);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::{dashboard, routes};

    #[test]
    fn every_route_has_the_class_its_clients_need() {
        let class = |method: &str, path: &str| {
            let route = routes::ROUTES
                .iter()
                .chain(dashboard::ROUTES)
                .find(|r| r.method == method && r.path == path)
                .unwrap_or_else(|| panic!("{method} {path}"));
            RouteClass::of(route)
        };
        assert_eq!(class("GET", "/healthz"), RouteClass::Probe);
        assert_eq!(class("GET", "/readyz"), RouteClass::Probe);
        assert_eq!(class("GET", "/metrics"), RouteClass::Probe);
        assert_eq!(class("GET", "/v1/simulations"), RouteClass::Read);
        assert_eq!(class("GET", "/"), RouteClass::Read);
        assert_eq!(class("POST", "/v1/jobs"), RouteClass::Write);
        assert_eq!(class("DELETE", "/v1/simulations/{id}"), RouteClass::Write);
        assert_eq!(class("POST", "/session"), RouteClass::SignIn);
        assert_eq!(class("POST", "/session/end"), RouteClass::SignIn);
        assert_eq!(
            class("PUT", "/v1/simulations/{id}/snapshots/{label}"),
            RouteClass::Upload
        );
    }

    #[test]
    fn a_token_has_at_most_its_upload_slots_and_gets_them_back() {
        let slots = Arc::new(UploadSlots::default());
        let a = slots.acquire(1, 2).unwrap();
        let _b = slots.acquire(1, 2).unwrap();
        let refused = slots.acquire(1, 2).unwrap_err();
        assert_eq!(refused.status(), StatusCode::TOO_MANY_REQUESTS);
        // Another token is not affected.
        let _c = slots.acquire(2, 2).unwrap();
        drop(a);
        assert_eq!(slots.count(1), 1);
        let _d = slots.acquire(1, 2).unwrap();
        assert_eq!(slots.count(1), 2);
    }

    async fn read_all(body: Body) -> Result<Vec<u8>, axum::Error> {
        axum::body::to_bytes(body, usize::MAX)
            .await
            .map(|b| b.to_vec())
    }

    #[tokio::test]
    async fn a_stalled_body_times_out_and_a_steady_one_does_not() {
        // A body that sends a chunk every 100 ms, five times, then ends.
        let steady = || {
            let (tx, rx) = tokio::sync::mpsc::channel::<Result<Bytes, std::io::Error>>(1);
            tokio::spawn(async move {
                for _ in 0..5 {
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    let _ = tx.send(Ok(Bytes::from_static(b"x"))).await;
                }
            });
            Body::from_stream(tokio_stream(rx))
        };
        // Idle: no gap reaches 300 ms, so the whole 0.5 s body arrives.
        let expired = Arc::new(AtomicBool::new(false));
        let body = Body::new(TimedBody::new(
            steady(),
            BodyTime::Idle(Duration::from_millis(300)),
            expired.clone(),
        ));
        assert_eq!(read_all(body).await.unwrap(), b"xxxxx");
        assert!(!expired.load(Ordering::Relaxed));
        // A deadline of 300 ms ends the same body.
        let body = Body::new(TimedBody::new(
            steady(),
            BodyTime::Deadline(Duration::from_millis(300)),
            expired.clone(),
        ));
        assert!(read_all(body).await.is_err());
        assert!(expired.load(Ordering::Relaxed));
        // Idle, and nothing ever comes.
        let (_tx, rx) = tokio::sync::mpsc::channel::<Result<Bytes, std::io::Error>>(1);
        let expired = Arc::new(AtomicBool::new(false));
        let body = Body::new(TimedBody::new(
            Body::from_stream(tokio_stream(rx)),
            BodyTime::Idle(Duration::from_millis(300)),
            expired.clone(),
        ));
        assert!(read_all(body).await.is_err());
        assert!(expired.load(Ordering::Relaxed));
    }

    /// A receiver as a stream (without a stream crate).
    fn tokio_stream<T: Send + 'static>(
        rx: tokio::sync::mpsc::Receiver<T>,
    ) -> impl futures_core::Stream<Item = T> + Send + 'static {
        struct Rx<T>(tokio::sync::mpsc::Receiver<T>);
        impl<T> futures_core::Stream for Rx<T> {
            type Item = T;
            fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<T>> {
                self.0.poll_recv(cx)
            }
        }
        Rx(rx)
    }
}
