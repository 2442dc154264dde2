//! Errors as RFC 9457 problem documents (`application/problem+json`) with a stable `type`, and
//! the JSON body extractor that turns every kind of bad body into one.

use axum::extract::rejection::BytesRejection;
use axum::extract::{FromRequest, Request};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use serde::de::DeserializeOwned;
use utoipa::ToSchema;

/// A problem document.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct Problem {
    /// Stable identifier of the kind of problem: `urn:carpal:problem:SLUG`.
    #[serde(rename = "type")]
    pub kind: String,
    /// Short summary of the kind.
    pub title: &'static str,
    /// HTTP status.
    pub status: u16,
    /// What was wrong with this request.
    pub detail: String,
    /// The field it is about, when it is about one (`exercises[0].amplitude_pct`,
    /// `bounds.theta_max_deg.FE`): for a form to show the error beside it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

/// Errors a handler returns.
#[derive(Debug)]
pub enum ApiError {
    /// 400: not JSON, or a query that does not parse.
    Malformed(String),
    /// 401.
    Unauthenticated,
    /// 403.
    Forbidden(String),
    /// 404.
    NotFound(String),
    /// 405.
    MethodNotAllowed,
    /// 409.
    Conflict(String),
    /// 410: what was asked for was removed for good (raw samples past retention).
    Gone(String),
    /// 413.
    TooLarge,
    /// 415.
    UnsupportedMediaType,
    /// 422: well-formed but invalid.
    Invalid(String),
    /// 422 about one field: its path, and what is wrong with it.
    InvalidField(String, String),
    /// 429.
    RateLimited,
    /// 500: logged, never detailed to the client.
    Internal(String),
    /// 502: another node, asked on the caller's behalf, did not answer.
    BadGateway(String),
    /// 503.
    Unavailable(String),
    /// 507: too little free space for the database to record what was asked.
    InsufficientStorage(String),
}

impl ApiError {
    fn parts(&self) -> (StatusCode, &'static str, &'static str, String) {
        use ApiError::*;
        match self {
            Malformed(d) => (
                StatusCode::BAD_REQUEST,
                "malformed",
                "Malformed request",
                d.clone(),
            ),
            Unauthenticated => (
                StatusCode::UNAUTHORIZED,
                "unauthenticated",
                "Not signed in",
                "sign in: POST /api/v1/auth/login, then send the cookie or a bearer token".into(),
            ),
            Forbidden(d) => (
                StatusCode::FORBIDDEN,
                "forbidden",
                "Not allowed for this role",
                d.clone(),
            ),
            NotFound(d) => (StatusCode::NOT_FOUND, "not-found", "Not found", d.clone()),
            MethodNotAllowed => (
                StatusCode::METHOD_NOT_ALLOWED,
                "method-not-allowed",
                "Method not allowed",
                "this route does not take this method; see /api/v1/openapi.json".into(),
            ),
            Conflict(d) => (
                StatusCode::CONFLICT,
                "conflict",
                "Not possible in this state",
                d.clone(),
            ),
            Gone(d) => (StatusCode::GONE, "gone", "No longer kept", d.clone()),
            TooLarge => (
                StatusCode::PAYLOAD_TOO_LARGE,
                "too-large",
                "Request body too large",
                format!("the body limit is {} bytes", super::BODY_LIMIT),
            ),
            UnsupportedMediaType => (
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported-media-type",
                "Unsupported media type",
                "send the body as application/json".into(),
            ),
            Invalid(d) => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "invalid",
                "Invalid request",
                d.clone(),
            ),
            InvalidField(f, d) => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "invalid",
                "Invalid request",
                format!("{f}: {d}"),
            ),
            RateLimited => (
                StatusCode::TOO_MANY_REQUESTS,
                "rate-limited",
                "Too many attempts",
                "too many logins for this user name or from this address; retry after the \
                 Retry-After seconds"
                    .into(),
            ),
            Internal(_) => (
                StatusCode::INTERNAL_SERVER_ERROR,
                "internal",
                "Internal error",
                "the server could not complete the request; it has been logged".into(),
            ),
            BadGateway(d) => (
                StatusCode::BAD_GATEWAY,
                "bad-gateway",
                "Another node did not answer",
                d.clone(),
            ),
            Unavailable(d) => (
                StatusCode::SERVICE_UNAVAILABLE,
                "unavailable",
                "Unavailable",
                d.clone(),
            ),
            InsufficientStorage(d) => (
                StatusCode::INSUFFICIENT_STORAGE,
                "insufficient-storage",
                "Not enough storage",
                d.clone(),
            ),
        }
    }

    /// The problem document.
    pub fn problem(&self) -> Problem {
        let (status, slug, title, detail) = self.parts();
        Problem {
            kind: format!("urn:carpal:problem:{slug}"),
            title,
            status: status.as_u16(),
            detail,
            field: match self {
                ApiError::InvalidField(f, _) => Some(f.clone()),
                _ => None,
            },
        }
    }
}

impl From<crate::store::Error> for ApiError {
    fn from(e: crate::store::Error) -> Self {
        ApiError::Internal(format!("storage: {e}"))
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal(why) = &self {
            tracing::error!("internal error: {why}");
        }
        let p = self.problem();
        let status = StatusCode::from_u16(p.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        let body = serde_json::to_string(&p).unwrap_or_default();
        (
            status,
            [(header::CONTENT_TYPE, "application/problem+json")],
            body,
        )
            .into_response()
    }
}

/// Handler result.
pub type ApiResult<T> = Result<T, ApiError>;

/// A JSON body parsed into `T`; every failure is a problem document (415, 413, 400 or 422).
pub struct ApiJson<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let is_json = req
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.split(';').next())
            .is_some_and(|m| {
                // Media types are case-insensitive (RFC 9110 §8.3.1).
                let m = m.trim().to_ascii_lowercase();
                m == "application/json" || m.ends_with("+json")
            });
        if !is_json {
            return Err(ApiError::UnsupportedMediaType);
        }
        let bytes =
            axum::body::Bytes::from_request(req, state)
                .await
                .map_err(|e: BytesRejection| {
                    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
                        ApiError::TooLarge
                    } else {
                        ApiError::Malformed("cannot read the request body".into())
                    }
                })?;
        parse_json(&bytes).map(ApiJson)
    }
}

/// Parse a JSON body: syntax errors are 400, type and field errors 422.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> ApiResult<T> {
    // The syntax of the whole body first: a body that is not JSON is a 400 even when its
    // beginning already has a wrong field.
    serde_json::from_slice::<serde::de::IgnoredAny>(bytes)
        .map_err(|e| ApiError::Malformed(format!("the body is not valid JSON: {e}")))?;
    // PostgreSQL's text cannot hold U+0000 (it would be a 500 there), and no field has a use
    // for it: refused on either backend, naming the field. In JSON it can only be `\u0000`.
    // (A body that is well-formed but no `Value`, a number beyond a double, is left to the
    // typed parsing below, which says what is wrong.)
    if bytes.windows(6).any(|w| w == b"\\u0000")
        && let Ok(v) = serde_json::from_slice::<serde_json::Value>(bytes)
        && let Some(path) = nul_at(&v, String::new())
    {
        return Err(ApiError::InvalidField(path, NUL.into()));
    }
    // Well-formed: what is left is a wrong field, type or value (such as a number too large
    // for a double, 1e400).
    // The error names the field it is about (`limits.range_deg.FE: invalid length 1, …`).
    serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_slice(bytes)).map_err(
        |e| match e.path().to_string() {
            p if p == "." => ApiError::Invalid(e.into_inner().to_string()),
            p => ApiError::InvalidField(p, e.into_inner().to_string()),
        },
    )
}

const NUL: &str = "text may not contain the NUL character (U+0000)";

/// Where in `v` a string (a value or a key) holds U+0000: its path (`notes`, `items[2].code`;
/// `.` for the body itself).
fn nul_at(v: &serde_json::Value, path: String) -> Option<String> {
    use serde_json::Value;
    let here = || {
        if path.is_empty() {
            ".".to_owned()
        } else {
            path.clone()
        }
    };
    match v {
        Value::String(s) if s.contains('\0') => Some(here()),
        Value::Array(items) => items
            .iter()
            .enumerate()
            .find_map(|(i, x)| nul_at(x, format!("{path}[{i}]"))),
        Value::Object(fields) => fields.iter().find_map(|(k, x)| {
            let at = if path.is_empty() {
                k.clone()
            } else {
                format!("{path}.{k}")
            };
            if k.contains('\0') {
                Some(at)
            } else {
                nul_at(x, at)
            }
        }),
        _ => None,
    }
}

/// Query parameters parsed into `T`; a bad query is a 400 problem.
pub struct ApiQuery<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> axum::extract::FromRequestParts<S> for ApiQuery<T> {
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        _: &S,
    ) -> Result<Self, ApiError> {
        if parts.uri.query().is_some_and(|q| q.contains("%00")) {
            return Err(ApiError::Malformed(format!("query parameters: {NUL}")));
        }
        axum::extract::Query::<T>::try_from_uri(&parts.uri)
            .map(|q| ApiQuery(q.0))
            .map_err(|e| ApiError::Malformed(e.body_text()))
    }
}

/// A numeric id in the path; anything else is a 400 problem.
pub struct Id(pub i64);

impl<S: Send + Sync> axum::extract::FromRequestParts<S> for Id {
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        state: &S,
    ) -> Result<Self, ApiError> {
        axum::extract::Path::<i64>::from_request_parts(parts, state)
            .await
            .map(|p| Id(p.0))
            .map_err(|_| ApiError::Malformed("the id in the path must be an integer".into()))
    }
}
