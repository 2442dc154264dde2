//! The HTTP API (DESIGN §6): REST under `/api/v1` with its OpenAPI document generated from the
//! handlers (utoipa), the live WebSocket, errors as problem documents. docs/api.md explains it.

pub mod assessments;
pub mod audit;
pub mod auth;
#[cfg(test)]
mod auth_tests;
pub mod catalog;
pub mod device;
pub mod error;
pub mod exercises;
pub mod guard;
pub mod lab;
pub mod live;
pub mod metrics;
pub mod patients;
pub mod permissions;
pub mod relay;
pub mod robots;
pub mod schemas;
pub mod sessions;
pub mod throttle;
pub mod users;
pub mod web;

use crate::session::Robot;
use crate::store::Store;
use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::Request;
use axum::routing::get;
use error::ApiError;
use std::sync::Arc;
use tower_http::CompressionLevel;
use tower_http::compression::CompressionLayer;
use tower_http::compression::predicate::{DefaultPredicate, NotForContentType, Predicate};
use tower_http::trace::TraceLayer;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;
use utoipa_swagger_ui::SwaggerUi;

/// Largest request body (bytes).
pub const BODY_LIMIT: usize = 64 * 1024;

/// What every handler can reach.
#[derive(Clone)]
pub struct AppState {
    /// This node and the robot it drives.
    pub node: Arc<crate::session::node::Node>,
    /// The database.
    pub store: Store,
    /// The robot.
    pub robot: Arc<Robot>,
    /// Login attempts per user name and address.
    pub limiter: Arc<auth::LoginLimiter>,
    /// Password hashing, bounded (login, new passwords).
    pub hasher: Arc<throttle::HashGate>,
    /// Recently validated tokens.
    pub tokens: Arc<auth::TokenCache>,
    /// Becomes true when the server shuts down (live streams close).
    pub shutdown: tokio::sync::watch::Receiver<bool>,
    /// One controller-lab comparison at a time (it takes a core while it runs).
    pub lab: Arc<tokio::sync::Semaphore>,
    /// Audit entries written after the answer (the e-stop's), retried until written.
    pub audits: Arc<crate::store::audit_queue::AuditQueue>,
    /// The dashboard's idle logout (s; 0: never), told to it by `GET /me`.
    pub idle_logout_s: u32,
}

#[derive(OpenApi)]
#[openapi(
    info(title = "Carpal session server", description = "Rehabilitation sessions on a \
        pneumatic-muscle wrist robot. Every route but /healthz and /auth/login needs the \
        carpal_session cookie or a bearer token. Errors are RFC 9457 problem documents. \
        See docs/api.md."),
    servers((url = "/api/v1")),
    components(schemas(error::Problem)),
    modifiers(&Security),
)]
struct ApiDoc;

struct Security;

impl utoipa::Modify for Security {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{
            ApiKey, ApiKeyValue, HttpAuthScheme, HttpBuilder, SecurityScheme,
        };
        let c = openapi.components.get_or_insert_with(Default::default);
        c.add_security_scheme(
            "bearer",
            SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
        );
        c.add_security_scheme(
            "cookie",
            SecurityScheme::ApiKey(ApiKey::Cookie(ApiKeyValue::new(auth::COOKIE))),
        );
        openapi.security = Some(vec![
            utoipa::openapi::security::SecurityRequirement::new("bearer", Vec::<String>::new()),
            utoipa::openapi::security::SecurityRequirement::new("cookie", Vec::<String>::new()),
        ]);
    }
}

/// The REST routes and their OpenAPI document (completed by [`schemas::complete`]).
pub fn api() -> (Router<AppState>, serde_json::Value) {
    let (router, doc) = OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(auth::login))
        .routes(routes!(auth::logout))
        .routes(routes!(auth::me))
        .routes(routes!(users::create_user, users::list_users))
        .routes(routes!(users::change_user, users::remove_user))
        .routes(routes!(audit::audit))
        .routes(routes!(patients::create, patients::list))
        .routes(routes!(patients::get, patients::patch, patients::delete))
        .routes(routes!(patients::history))
        .routes(routes!(patients::range_history))
        .routes(routes!(patients::progress))
        .routes(routes!(assessments::create, assessments::list))
        .routes(routes!(assessments::get))
        .routes(routes!(assessments::stop))
        .routes(routes!(assessments::accept))
        .routes(routes!(exercises::exercises))
        .routes(routes!(exercises::plan))
        .routes(routes!(exercises::get_program, exercises::put_program))
        .routes(routes!(catalog::trajectories))
        .routes(routes!(catalog::preview))
        .routes(routes!(catalog::controllers))
        .routes(routes!(catalog::check))
        .routes(routes!(lab::compare_controllers))
        .routes(routes!(sessions::create, sessions::list))
        .routes(routes!(sessions::get, sessions::patch, sessions::cancel))
        .routes(routes!(sessions::repeat))
        .routes(routes!(sessions::start))
        .routes(routes!(sessions::stop))
        .routes(routes!(sessions::samples_csv))
        .routes(routes!(sessions::samples_parquet))
        .routes(routes!(sessions::samples_decimated))
        .routes(routes!(sessions::notes))
        .routes(routes!(metrics::metrics))
        .routes(routes!(robots::robots))
        .routes(routes!(robots::estop))
        .routes(routes!(device::device))
        .routes(routes!(device::estop))
        .routes(routes!(device::reset))
        .routes(routes!(device::healthz))
        .split_for_parts();
    (router, schemas::complete(doc))
}

/// Bodies larger than [`BODY_LIMIT`] are read and thrown away up to this many bytes before the
/// 413, so the client gets its answer instead of a connection reset.
pub const DRAIN_LIMIT: usize = 1024 * 1024;

/// Read every request body before routing, up to [`BODY_LIMIT`]: a request refused early (401,
/// 403, 415) then leaves nothing unread on the connection, which stays usable. A larger body is
/// a 413 (drained up to [`DRAIN_LIMIT`], then `Connection: close`).
async fn read_body_first(
    req: Request<axum::body::Body>,
    next: axum::middleware::Next,
) -> axum::response::Response {
    use axum::response::IntoResponse;
    use futures_util::StreamExt;
    let (parts, body) = req.into_parts();
    let mut stream = body.into_data_stream();
    let (mut buf, mut total) = (Vec::new(), 0usize);
    while let Some(chunk) = stream.next().await {
        let Ok(chunk) = chunk else {
            return ApiError::Malformed("cannot read the request body".into()).into_response();
        };
        total += chunk.len();
        if total <= BODY_LIMIT {
            buf.extend_from_slice(&chunk);
        } else if total > DRAIN_LIMIT {
            break;
        }
    }
    if total > BODY_LIMIT {
        let mut res = ApiError::TooLarge.into_response();
        res.headers_mut().insert(
            axum::http::header::CONNECTION,
            axum::http::HeaderValue::from_static("close"),
        );
        return res;
    }
    next.run(Request::from_parts(parts, axum::body::Body::from(buf)))
        .await
}

/// The whole application.
pub fn app(state: AppState) -> Router {
    let (api, openapi) = api();
    let api = api
        .route("/live", get(live::live))
        .fallback(|| async { ApiError::NotFound("no such route".into()) })
        .method_not_allowed_fallback(|| async { ApiError::MethodNotAllowed });
    Router::new()
        .merge(SwaggerUi::new("/api/v1/docs").external_url_unchecked("/api/v1/openapi.json", openapi))
        .nest("/api/v1", api)
        .route("/healthz", get(device::healthz))
        .route("/metrics", get(metrics::metrics))
        .fallback(web::serve)
        // Cross-origin state changes and upgrades refused (after the body is read, before
        // any handler); every /api/ answer, refusals included, marked no-store.
        .layer(axum::middleware::from_fn(guard::same_origin))
        .layer(DefaultBodyLimit::max(BODY_LIMIT))
        .layer(axum::middleware::from_fn(read_body_first))
        .layer(axum::middleware::from_fn(guard::no_store))
        // The samples CSV: gzip only, at its fastest level, when the client asks (issue 15),
        // as it streams. Not brotli: at its default level it took the browser suite's report
        // past a minute (the report now reads a decimated series instead).
        .layer(
            CompressionLayer::new()
                .no_br()
                .no_deflate()
                .no_zstd()
                .quality(CompressionLevel::Fastest)
                .compress_when(|_, _, h: &axum::http::HeaderMap, _: &axum::http::Extensions| {
                    h.get(axum::http::header::CONTENT_TYPE)
                        .is_some_and(|v| v.as_bytes().starts_with(b"text/csv"))
                }),
        )
        // gzip or brotli when the client asks (issue 14: the dashboard's 227 KB went
        // uncompressed), at the fastest level: this machine's second core is the control
        // thread's neighbour. The CSV has its own layer, above. The default predicate leaves
        // small bodies, images and event streams alone; a WebSocket upgrade has no body to
        // compress.
        .layer(
            CompressionLayer::new()
                .quality(CompressionLevel::Fastest)
                .compress_when(
                    DefaultPredicate::new()
                        .and(NotForContentType::const_new("text/csv"))
                        // Compressed already (zstd, per column).
                        .and(NotForContentType::const_new("application/vnd.apache.parquet")),
                ),
        )
        // Method and path only: query strings and bodies may hold patient data.
        .layer(TraceLayer::new_for_http().make_span_with(|req: &Request<_>| {
            tracing::info_span!("http", method = %req.method(), path = %req.uri().path())
        }))
        .with_state(state)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The document is the contract: every `{param}` of a path is declared as a path
    /// parameter, every other parameter is in the query, and every route names its errors.
    #[test]
    fn the_openapi_document_declares_every_parameter_where_it_is() {
        let doc = serde_json::to_value(api().1).unwrap();
        let paths = doc["paths"].as_object().unwrap();
        assert!(paths.len() >= 20, "{} paths", paths.len());
        for (path, ops) in paths {
            let templated: Vec<&str> = path
                .split('/')
                .filter_map(|seg| seg.strip_prefix('{').and_then(|s| s.strip_suffix('}')))
                .collect();
            for (method, op) in ops.as_object().unwrap() {
                let params = op["parameters"].as_array().cloned().unwrap_or_default();
                for name in &templated {
                    let n = params
                        .iter()
                        .filter(|p| p["name"] == *name && p["in"] == "path")
                        .count();
                    assert_eq!(n, 1, "{method} {path}: path parameter {name}");
                }
                for p in &params {
                    if p["in"] == "path" {
                        assert!(
                            templated.contains(&p["name"].as_str().unwrap()),
                            "{method} {path}: {p}"
                        );
                    } else {
                        assert_eq!(p["in"], "query", "{method} {path}: {p}");
                    }
                }
                assert!(
                    op["responses"].as_object().is_some_and(|r| !r.is_empty()),
                    "{method} {path}"
                );
            }
        }
    }
}
