//! The route table: every route the service answers, whether it needs a token, and its
//! handler. The router is built from this table alone, and a test checks that
//! `openapi/openapi.json` describes exactly these routes and that each authenticated one
//! answers 401 without a token.

use axum::routing::{MethodRouter, delete, get, post};

use super::{AppState, health, simulations};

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
];
