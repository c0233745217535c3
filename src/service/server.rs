//! The router served over HTTP/1.1 on the bound socket through hyper's own connection, since
//! `axum::serve` cannot give the request headers a read timeout. The shutdown is the one
//! `axum::serve` had: on the signal no new connection is accepted, requests in flight finish,
//! idle connections close, and [`serve`] returns once every connection has ended.

use std::future::Future;
use std::time::Duration;

use axum::Router;
use hyper::server::conn::http1;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;

use super::limits::HEADER_READ_TIMEOUT;

/// Serves `app` on `listener` until `shutdown` resolves, then drains (see the module).
pub async fn serve(
    listener: TcpListener,
    app: Router,
    shutdown: impl Future<Output = ()> + Send + 'static,
) {
    let mut builder = http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(HEADER_READ_TIMEOUT);
    let graceful = GracefulShutdown::new();
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        let (stream, remote) = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok(accepted) => accepted,
                Err(e) => {
                    accept_failed(e).await;
                    continue;
                }
            },
            () = &mut shutdown => break,
        };
        let connection =
            builder.serve_connection(TokioIo::new(stream), TowerToHyperService::new(app.clone()));
        let connection = graceful.watch(connection);
        tokio::spawn(async move {
            if let Err(e) = connection.await {
                tracing::debug!(%remote, error = %e, "connection ended with an error");
            }
        });
    }
    drop(listener);
    graceful.shutdown().await;
}

/// After a failed accept: a connection that went away before it was accepted is nobody's
/// concern; anything else (out of file descriptors, most likely) is logged, and accepting
/// pauses for a second so that connections ending meanwhile can free some.
async fn accept_failed(e: std::io::Error) {
    use std::io::ErrorKind;
    if matches!(
        e.kind(),
        ErrorKind::ConnectionRefused | ErrorKind::ConnectionAborted | ErrorKind::ConnectionReset
    ) {
        return;
    }
    tracing::error!(error = %e, "accept failed");
    tokio::time::sleep(Duration::from_secs(1)).await;
}

/// Raises this process's soft limit of open files to its hard limit: every connection, staged
/// upload and database file is a descriptor, and the usual soft default of 1024 is reached by
/// a few hundred slow clients. Returns the soft limit in force afterwards (`None`: unlimited).
///
/// # Errors
/// When the kernel refuses the new limit.
#[cfg(unix)]
pub fn raise_open_files_limit() -> std::io::Result<Option<u64>> {
    use rustix::process::{Resource, Rlimit, getrlimit, setrlimit};
    // Where the hard limit is "unlimited", the kernel still refuses more than its own maximum.
    const CEILING: u64 = 1 << 20;
    let limit = getrlimit(Resource::Nofile);
    let wanted = limit.maximum.unwrap_or(CEILING);
    match limit.current {
        Some(current) if current < wanted => {
            setrlimit(
                Resource::Nofile,
                Rlimit {
                    current: Some(wanted),
                    maximum: limit.maximum,
                },
            )?;
            Ok(Some(wanted))
        }
        current => Ok(current),
    }
}

/// Elsewhere there is no such limit to raise.
///
/// # Errors
/// Never.
#[cfg(not(unix))]
pub fn raise_open_files_limit() -> std::io::Result<Option<u64>> {
    Ok(None)
}
