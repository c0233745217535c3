//! The route table: every route the service answers, whether it needs a token, and its
//! handler. The router is built from this table alone, and a test checks that
//! `openapi/openapi.json` describes exactly these routes and that each authenticated one
//! answers 401 without a token.
//!
//! Routes come in two classes. `PUT` routes take a raw file as their body (a snapshot upload,
//! up to `--max-upload-bytes`, streamed): they get neither the 1 MiB JSON body limit nor the
//! 30 s request timeout. Every other route takes JSON, or no body, and gets both. Each route
//! also counts against the concurrency limit of its class ([`super::limits::RouteClass`]).

use axum::routing::{MethodRouter, delete, get, post, put};

use super::{AppState, health, in_place, jobs, results, simulations, snapshots};

/// One route.
#[derive(Debug, Clone, Copy)]
pub struct Route {
    /// HTTP method, upper case.
    pub method: &'static str,
    /// Path in axum's (and OpenAPI's) `{param}` syntax.
    pub path: &'static str,
    /// Whether the route needs `Authorization: Bearer <token>`.
    pub auth: bool,
    /// The handler, as a method router for this one method.
    pub handler: fn() -> MethodRouter<AppState>,
}

impl Route {
    /// Whether the body is a streamed file (a `PUT`), which the JSON body limit and the request
    /// timeout do not apply to.
    pub fn streams_body(&self) -> bool {
        self.method == "PUT"
    }
}

/// Every route of the service.
pub const ROUTES: &[Route] = &[
    Route {
        method: "GET",
        path: "/healthz",
        auth: false,
        handler: || get(health::healthz),
    },
    Route {
        method: "GET",
        path: "/readyz",
        auth: false,
        handler: || get(health::readyz),
    },
    Route {
        method: "GET",
        path: "/openapi.json",
        auth: false,
        handler: || get(health::openapi),
    },
    Route {
        method: "GET",
        path: "/metrics",
        auth: false,
        handler: || get(health::metrics),
    },
    Route {
        method: "POST",
        path: "/v1/simulations",
        auth: true,
        handler: || post(simulations::create),
    },
    Route {
        method: "GET",
        path: "/v1/simulations",
        auth: true,
        handler: || get(simulations::list),
    },
    Route {
        method: "GET",
        path: "/v1/simulations/{id}",
        auth: true,
        handler: || get(simulations::get),
    },
    Route {
        method: "DELETE",
        path: "/v1/simulations/{id}",
        auth: true,
        handler: || delete(simulations::delete),
    },
    Route {
        method: "POST",
        path: "/v1/jobs",
        auth: true,
        handler: || post(jobs::create),
    },
    Route {
        method: "GET",
        path: "/v1/jobs",
        auth: true,
        handler: || get(jobs::list),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}",
        auth: true,
        handler: || get(jobs::get),
    },
    Route {
        method: "POST",
        path: "/v1/jobs/{id}/cancel",
        auth: true,
        handler: || post(jobs::cancel),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}/result",
        auth: true,
        handler: || get(results::result),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}/haloes",
        auth: true,
        handler: || get(results::haloes),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}/haloes.hdf5",
        auth: true,
        handler: || get(results::haloes_hdf5),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}/tables/amplitude",
        auth: true,
        handler: || get(results::amplitude_table),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}/tables/angle",
        auth: true,
        handler: || get(results::angle_table),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}/histograms/{name}",
        auth: true,
        handler: || get(results::histogram),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}/evolution",
        auth: true,
        handler: || get(results::evolution),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}/correlations",
        auth: true,
        handler: || get(results::correlations),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}/models",
        auth: true,
        handler: || get(results::models),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}/subsamples",
        auth: true,
        handler: || get(results::subsamples),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}/unbinding",
        auth: true,
        handler: || get(results::unbinding),
    },
    Route {
        method: "GET",
        path: "/v1/simulations/{id}/snapshots",
        auth: true,
        handler: || get(snapshots::list),
    },
    Route {
        method: "PUT",
        path: "/v1/simulations/{id}/snapshots/{label}",
        auth: true,
        handler: || put(snapshots::upload),
    },
    Route {
        method: "GET",
        path: "/v1/simulations/{id}/snapshots/{label}",
        auth: true,
        handler: || get(snapshots::get),
    },
    Route {
        method: "POST",
        path: "/v1/simulations/{id}/snapshots/{label}",
        auth: true,
        handler: || post(in_place::register),
    },
    Route {
        method: "GET",
        path: "/v1/import-roots",
        auth: true,
        handler: || get(in_place::roots),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}/figures",
        auth: true,
        handler: || get(results::figures),
    },
    Route {
        method: "GET",
        path: "/v1/jobs/{id}/figures/{file}",
        auth: true,
        handler: || get(results::figure),
    },
];
