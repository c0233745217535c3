//! Keyset pagination of the listings: the `cursor` and `limit` every listing's query string
//! takes ([`PageQuery`], flattened into a route's own query type) and the page it answers
//! ([`Page`]).

use serde::{Deserialize, Deserializer, Serialize};

use super::error::ApiError;

/// The page size of a listing without `limit`.
pub const DEFAULT_PAGE: u32 = 50;
/// The largest `limit` of a listing.
pub const MAX_PAGE: u32 = 500;

/// The query string of a listing, flattened into each listing's own query type
/// (`#[serde(flatten)] page: PageQuery`).
#[derive(Debug, Clone, Default, Deserialize)]
pub struct PageQuery {
    /// The `next_cursor` of the previous page.
    pub cursor: Option<String>,
    /// Page size, 1 to [`MAX_PAGE`].
    #[serde(default, deserialize_with = "limit_from_text")]
    pub limit: Option<u32>,
}

/// `limit` parsed from its text. A flattened struct is handed every value as a string (which
/// the derived number parsing refuses), and its errors carry no field path, so the message
/// names the field as the query string's own parsing does (`limit: invalid digit found in
/// string`).
fn limit_from_text<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Option<u32>, D::Error> {
    Option::<String>::deserialize(deserializer)?
        .map(|text| {
            text.parse()
                .map_err(|e| serde::de::Error::custom(format!("limit: {e}")))
        })
        .transpose()
}

impl PageQuery {
    /// The id to continue after and the page size.
    ///
    /// # Errors
    /// 400 for a cursor this service did not hand out or a limit out of range.
    pub fn resolve(&self) -> Result<(i64, u32), ApiError> {
        let after = match self.cursor.as_deref() {
            None | Some("") => 0,
            Some(c) => c
                .parse::<i64>()
                .ok()
                .filter(|&v| v >= 0)
                .ok_or_else(|| ApiError::BadRequest(format!("cursor {c:?} is not valid")))?,
        };
        let limit = self.limit.unwrap_or(DEFAULT_PAGE);
        if !(1..=MAX_PAGE).contains(&limit) {
            return Err(ApiError::BadRequest(format!(
                "limit must be between 1 and {MAX_PAGE}, not {limit}"
            )));
        }
        Ok((after, limit))
    }
}

/// A page of a listing.
#[derive(Debug, Clone, Serialize)]
pub struct Page<T> {
    /// The items, in id order.
    pub items: Vec<T>,
    /// Pass as `cursor` for the next page; `null` on the last.
    pub next_cursor: Option<String>,
}

impl<T> Page<T> {
    /// The page of `rows`, fetched with one row more than `limit` to learn whether another
    /// page follows; the cursor is the id of the last row kept.
    pub fn from_overfetched(mut rows: Vec<T>, limit: u32, id: impl Fn(&T) -> i64) -> Self {
        let more = rows.len() > limit as usize;
        rows.truncate(limit as usize);
        let next_cursor = more
            .then(|| rows.last().map(|r| id(r).to_string()))
            .flatten();
        Self {
            items: rows,
            next_cursor,
        }
    }
}

#[cfg(test)]
mod tests {
    use axum::extract::Query;
    use serde::de::DeserializeOwned;

    use super::super::jobs::JobQuery;
    use super::super::results::HaloQuery;
    use super::super::simulations::SimulationQuery;
    use super::*;

    /// The query as the route's extractor reads it, or the 400's detail.
    fn read<T: DeserializeOwned>(query: &str) -> Result<T, String> {
        let uri: axum::http::Uri = format!("/v1/x?{query}").parse().unwrap();
        Query::<T>::try_from_uri(&uri).map(|q| q.0).map_err(|e| {
            assert_eq!(e.status(), 400);
            e.body_text()
        })
    }

    const PREFIX: &str = "Failed to deserialize query string: ";

    #[test]
    fn every_listing_reads_cursor_and_limit() {
        let jobs: JobQuery = read("status=queued&cursor=7&limit=10&other=1").unwrap();
        assert_eq!(jobs.status.as_deref(), Some("queued"));
        assert_eq!(jobs.page.cursor.as_deref(), Some("7"));
        assert_eq!(jobs.page.limit, Some(10));
        let haloes: HaloQuery = read("limit=3&min_particles=20&max_particles=90").unwrap();
        assert_eq!(haloes.page.limit, Some(3));
        assert_eq!(haloes.page.cursor, None);
        assert_eq!(
            (haloes.min_particles, haloes.max_particles),
            (Some(20), Some(90))
        );
        let simulations: SimulationQuery = read("cursor=&limit=500").unwrap();
        assert_eq!(simulations.page.cursor.as_deref(), Some(""));
        assert_eq!(simulations.page.resolve().unwrap(), (0, 500));
        let empty: SimulationQuery = read("").unwrap();
        assert_eq!(empty.page.resolve().unwrap(), (0, DEFAULT_PAGE));
    }

    /// The details are those of the query types before the page was one flattened struct.
    #[test]
    fn a_limit_that_is_not_a_number_is_the_same_400_on_every_listing() {
        for (query, why) in [
            ("limit=x", "limit: invalid digit found in string"),
            ("limit=-1", "limit: invalid digit found in string"),
            ("limit=1.5", "limit: invalid digit found in string"),
            ("limit=", "limit: cannot parse integer from empty string"),
            (
                "limit=99999999999",
                "limit: number too large to fit in target type",
            ),
            ("limit=1&limit=2", "duplicate field `limit`"),
            ("cursor=1&cursor=2", "duplicate field `cursor`"),
        ] {
            let expected = Err(format!("{PREFIX}{why}"));
            assert_eq!(read::<JobQuery>(query).map(|_| ()), expected, "{query}");
            assert_eq!(read::<HaloQuery>(query).map(|_| ()), expected, "{query}");
            assert_eq!(
                read::<SimulationQuery>(query).map(|_| ()),
                expected,
                "{query}"
            );
        }
        assert_eq!(
            read::<JobQuery>("status=a&status=b").map(|_| ()),
            Err(format!("{PREFIX}duplicate field `status`"))
        );
    }

    #[test]
    fn a_negative_or_fractional_particle_count_is_a_400() {
        for (query, why) in [
            (
                "min_particles=-3",
                "min_particles: invalid digit found in string",
            ),
            (
                "max_particles=1.5",
                "max_particles: invalid digit found in string",
            ),
            (
                "min_particles=",
                "min_particles: cannot parse integer from empty string",
            ),
            (
                "min_particles=18446744073709551616",
                "min_particles: number too large to fit in target type",
            ),
        ] {
            assert_eq!(
                read::<HaloQuery>(query).map(|_| ()),
                Err(format!("{PREFIX}{why}")),
                "{query}"
            );
        }
    }

    #[test]
    fn cursors_and_limits_out_of_range_are_refused_when_resolved() {
        let resolve = |query: &str| {
            read::<SimulationQuery>(query)
                .unwrap()
                .page
                .resolve()
                .map_err(|e| e.to_string())
        };
        assert_eq!(resolve("cursor=12&limit=1"), Ok((12, 1)));
        assert_eq!(
            resolve("cursor=zz"),
            Err("cursor \"zz\" is not valid".into())
        );
        assert_eq!(
            resolve("cursor=-4"),
            Err("cursor \"-4\" is not valid".into())
        );
        assert_eq!(
            resolve("limit=0"),
            Err("limit must be between 1 and 500, not 0".into())
        );
        assert_eq!(
            resolve("limit=501"),
            Err("limit must be between 1 and 500, not 501".into())
        );
    }
}
