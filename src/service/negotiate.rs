//! Content negotiation. A table or the per-halo records come as JSON or CSV, chosen by
//! `?format=json|csv` or else by the request's `Accept` (JSON when both are equally welcome,
//! or when there is no `Accept`). On every `/v1` route a representation the `Accept` does not
//! take is a 406, never a 200 in another type: a `GET` is checked against the type its answer
//! has, any other method before it runs (its answers are JSON), so that a 406 never follows a
//! change it made.

use axum::extract::Request;
use axum::http::{HeaderMap, Method, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde::Deserialize;

use super::error::ApiError;

/// A representation of a table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// `application/json`.
    Json,
    /// `text/csv` (RFC 4180, with a header line).
    Csv,
}

/// CSV's media type, with its header line declared.
pub const CSV: &str = "text/csv; charset=utf-8; header=present";

/// The `format` of a query string.
#[derive(Debug, Clone, Default, Deserialize)]
pub struct FormatQuery {
    /// `json` or `csv`; overrides `Accept`.
    pub format: Option<String>,
}

/// The representation a request asks for, of a route that has a CSV form if `csv`.
///
/// # Errors
/// 400 for an unknown `format`, 406 when neither the query nor `Accept` allows one the route
/// has.
pub fn choose(headers: &HeaderMap, format: Option<&str>, csv: bool) -> Result<Format, ApiError> {
    let has = if csv { "JSON or CSV" } else { "JSON only" };
    match format {
        Some("json") => return Ok(Format::Json),
        Some("csv") if csv => return Ok(Format::Csv),
        Some("csv") => {
            return Err(ApiError::NotAcceptable(format!(
                "this route has no CSV form ({has})"
            )));
        }
        Some(other) => {
            return Err(ApiError::BadRequest(format!(
                "format must be json or csv, not {other:?}"
            )));
        }
        None => {}
    }
    let Some(accept) = accept(headers) else {
        return Ok(Format::Json);
    };
    let json = quality(accept, "application/json");
    let text = if csv {
        quality(accept, "text/csv")
    } else {
        0.0
    };
    if json <= 0.0 && text <= 0.0 {
        return Err(not_acceptable(accept, has));
    }
    Ok(if text > json {
        Format::Csv
    } else {
        Format::Json
    })
}

fn not_acceptable(accept: &str, has: &str) -> ApiError {
    let shown: String = accept.chars().take(200).collect();
    ApiError::NotAcceptable(format!(
        "Accept: {shown:?} takes no representation this route has ({has}); send \
         Accept: application/json (or text/csv where a route has it), or ?format="
    ))
}

fn accept(headers: &HeaderMap) -> Option<&str> {
    headers
        .get(header::ACCEPT)
        .and_then(|v| v.to_str().ok())
        .map(str::trim)
        .filter(|a| !a.is_empty())
}

/// The weight `accept` gives `media` (`type/subtype`, parameters ignored): that of its most
/// specific matching range (RFC 9110 §12.5.1), 0 if none matches. An unparsable range matches
/// nothing, and an unparsable weight counts as 1.
pub fn quality(accept: &str, media: &str) -> f32 {
    let (ty, sub) = media.split_once('/').unwrap_or((media, ""));
    let mut best: Option<(u8, f32)> = None;
    for range in accept.split(',') {
        let mut parts = range.split(';');
        let Some((rty, rsub)) = parts.next().map(str::trim).and_then(|r| r.split_once('/')) else {
            continue;
        };
        let (rty, rsub) = (rty.trim(), rsub.trim());
        let specificity = match (rty, rsub) {
            ("*", "*") => 0,
            (t, "*") if t.eq_ignore_ascii_case(ty) => 1,
            (t, s) if t.eq_ignore_ascii_case(ty) && s.eq_ignore_ascii_case(sub) => 2,
            _ => continue,
        };
        let q = parts
            .filter_map(|p| p.split_once('='))
            .find(|(k, _)| k.trim().eq_ignore_ascii_case("q"))
            .map_or(1.0, |(_, v)| v.trim().parse::<f32>().unwrap_or(1.0))
            .clamp(0.0, 1.0);
        if best.is_none_or(|(s, _)| specificity > s) {
            best = Some((specificity, q));
        }
    }
    best.map_or(0.0, |(_, q)| q)
}

/// The 406 of every `/v1` route (see the module).
pub async fn enforce_accept(request: Request, next: Next) -> Response {
    if !request.uri().path().starts_with("/v1/") {
        return next.run(request).await;
    }
    let Some(accept) = accept(request.headers()).map(str::to_string) else {
        return next.run(request).await;
    };
    let get = matches!(*request.method(), Method::GET | Method::HEAD);
    if !get && quality(&accept, "application/json") <= 0.0 {
        return not_acceptable(&accept, "JSON only").into_response();
    }
    let response = next.run(request).await;
    if !get || !response.status().is_success() {
        return response;
    }
    let media = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .map(|v| v.split(';').next().unwrap_or("").trim().to_string());
    match media {
        Some(m) if quality(&accept, &m) <= 0.0 => {
            not_acceptable(&accept, &format!("this answer is {m}")).into_response()
        }
        _ => response,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_most_specific_range_decides() {
        assert_eq!(quality("text/csv", "text/csv"), 1.0);
        assert_eq!(quality("text/*;q=0.5, text/csv;q=0", "text/csv"), 0.0);
        assert_eq!(quality("text/*;q=0.5", "text/csv"), 0.5);
        assert_eq!(
            quality("*/*;q=0.1, application/json", "application/json"),
            1.0
        );
        assert_eq!(quality("*/*;q=0.1", "application/json"), 0.1);
        assert_eq!(quality("image/png", "application/json"), 0.0);
        assert_eq!(quality("garbage", "application/json"), 0.0);
        assert_eq!(quality("TEXT/CSV ; Q=0.7", "text/csv"), 0.7);
    }

    fn headers(accept: &str) -> HeaderMap {
        let mut h = HeaderMap::new();
        h.insert(header::ACCEPT, accept.parse().unwrap());
        h
    }

    #[test]
    fn the_query_wins_then_the_higher_weight_then_json() {
        let h = headers("text/csv");
        assert_eq!(choose(&h, None, true).unwrap(), Format::Csv);
        assert_eq!(choose(&h, Some("json"), true).unwrap(), Format::Json);
        assert_eq!(choose(&headers("*/*"), None, true).unwrap(), Format::Json);
        assert_eq!(choose(&HeaderMap::new(), None, true).unwrap(), Format::Json);
        assert_eq!(
            choose(&headers("application/json;q=0.5, text/csv"), None, true).unwrap(),
            Format::Csv
        );
        assert_eq!(
            choose(&HeaderMap::new(), Some("csv"), true).unwrap(),
            Format::Csv
        );
        assert!(matches!(
            choose(&h, None, false),
            Err(ApiError::NotAcceptable(_))
        ));
        assert!(matches!(
            choose(&headers("image/png"), None, true),
            Err(ApiError::NotAcceptable(_))
        ));
        assert!(matches!(
            choose(&HeaderMap::new(), Some("xml"), true),
            Err(ApiError::BadRequest(_))
        ));
        assert!(matches!(
            choose(&HeaderMap::new(), Some("csv"), false),
            Err(ApiError::NotAcceptable(_))
        ));
    }
}
