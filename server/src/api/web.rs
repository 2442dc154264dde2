//! The dashboard (docs/dashboard.md): the files of `web/`, embedded in the binary so a release
//! build is one file, served at `/` (index.html) and by path. Anything else outside `/api` is a
//! 404 problem document. A test checks that every file in `web/` is in [`FILES`].

use super::error::ApiError;
use axum::http::{HeaderValue, Method, StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};

macro_rules! files {
    ($($path:literal),* $(,)?) => {
        &[$(($path, include_bytes!(concat!("../../../web/", $path)) as &[u8])),*]
    };
}

/// Every file of `web/`, by its path under it.
pub const FILES: &[(&str, &[u8])] = files![
    "index.html",
    "css/app.css",
    "js/api.js",
    "js/app.js",
    "js/live-worker.js",
    "js/plot.js",
    "js/roles.js",
    "js/util.js",
    "js/views/assessment.js",
    "js/views/history.js",
    "js/views/lab.js",
    "js/views/live.js",
    "js/views/login.js",
    "js/views/patients.js",
    "js/views/report.js",
    "js/views/robots.js",
    "js/views/setup.js",
    "js/views/today.js",
    "js/views/users.js",
    "vendor/README",
    "vendor/uPlot.LICENSE",
    "vendor/uPlot.esm.js",
    "vendor/uPlot.min.css",
];

/// Only this origin: no CDN, no inline script, no framing.
const CSP: &str = "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; \
    connect-src 'self'; worker-src 'self'; object-src 'none'; base-uri 'none'; \
    frame-ancestors 'none'; form-action 'self'";

fn content_type(path: &str) -> &'static str {
    match path.rsplit_once('.').map(|(_, ext)| ext) {
        Some("html") => "text/html; charset=utf-8",
        Some("js") => "text/javascript; charset=utf-8",
        Some("css") => "text/css; charset=utf-8",
        Some("json") => "application/json",
        Some("svg") => "image/svg+xml",
        Some("png") => "image/png",
        _ => "text/plain; charset=utf-8",
    }
}

/// The version of the dashboard's files: a hash of all of them, so any change to any file
/// gives every file a new URL (`/v/VERSION/js/app.js`), and a browser may keep each URL for a
/// year without asking again.
pub fn version() -> &'static str {
    static VERSION: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
        use std::hash::{Hash, Hasher};
        // SipHash with fixed keys: the same files give the same version in every process.
        let mut h = std::hash::DefaultHasher::new();
        FILES.hash(&mut h);
        format!("{:016x}", h.finish())
    });
    &VERSION
}

/// index.html with its references to the files made versioned (`"/js/` becomes
/// `"/v/VERSION/js/`); the modules' relative imports then resolve inside the version too.
fn index_html() -> &'static [u8] {
    static INDEX: std::sync::LazyLock<Vec<u8>> = std::sync::LazyLock::new(|| {
        let raw = FILES
            .iter()
            .find(|(p, _)| *p == "index.html")
            .map_or(&b""[..], |(_, b)| b);
        let mut html = String::from_utf8_lossy(raw).into_owned();
        for dir in ["css", "js", "vendor"] {
            html = html.replace(&format!("\"/{dir}/"), &format!("\"/v/{}/{dir}/", version()));
        }
        html.into_bytes()
    });
    &INDEX
}

/// How long a browser may keep a file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Caching {
    /// Ask again every time (index.html, and files by their unversioned path).
    Revalidate,
    /// Keep it: its URL names this version of the files.
    Immutable,
}

/// The file at `path` (`/` is index.html, `/v/VERSION/...` a file of this version), if it is
/// one of the dashboard's: its content type, body and caching.
pub fn lookup(path: &str) -> Option<(&'static str, &'static [u8], Caching)> {
    let path = path.trim_start_matches('/');
    let (rel, caching) = match path.strip_prefix("v/") {
        Some(rest) => {
            // Only this version: a file of another under this URL would be kept for a year.
            let rest = rest.strip_prefix(version())?.strip_prefix('/')?;
            (rest, Caching::Immutable)
        }
        None => (path, Caching::Revalidate),
    };
    if rel.is_empty() || rel == "index.html" {
        return Some((
            "text/html; charset=utf-8",
            index_html(),
            Caching::Revalidate,
        ));
    }
    FILES
        .iter()
        .find(|(p, _)| *p == rel)
        .map(|&(p, body)| (content_type(p), body, caching))
}

/// The fallback for every path the API does not route: a dashboard file, or a 404 problem.
pub async fn serve(method: Method, uri: Uri) -> Response {
    let Some((ctype, body, caching)) = lookup(uri.path()) else {
        return ApiError::NotFound("no such route".into()).into_response();
    };
    if method != Method::GET && method != Method::HEAD {
        return ApiError::MethodNotAllowed.into_response();
    }
    let mut res = (StatusCode::OK, body).into_response();
    let h = res.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(ctype));
    h.insert(
        header::CACHE_CONTROL,
        HeaderValue::from_static(match caching {
            // The files change with the binary: revalidate rather than run a stale page.
            Caching::Revalidate => "no-cache",
            Caching::Immutable => "public, max-age=31536000, immutable",
        }),
    );
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    res
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn walk(dir: &Path, base: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, base, out);
            } else {
                out.push(
                    p.strip_prefix(base)
                        .unwrap()
                        .to_string_lossy()
                        .replace('\\', "/"),
                );
            }
        }
    }

    #[test]
    fn every_file_in_web_is_embedded_and_nothing_else() {
        let web = Path::new(env!("CARGO_MANIFEST_DIR")).join("../web");
        let mut on_disk = Vec::new();
        walk(&web, &web, &mut on_disk);
        on_disk.sort();
        let mut table: Vec<String> = FILES.iter().map(|(p, _)| p.to_string()).collect();
        table.sort();
        assert_eq!(
            on_disk, table,
            "web/ and web::FILES differ: add the file to FILES"
        );
        for (p, body) in FILES {
            assert_eq!(*body, std::fs::read(web.join(p)).unwrap().as_slice(), "{p}");
        }
    }

    #[test]
    fn versioned_paths_are_immutable_and_index_html_points_at_them() {
        let v = version();
        assert_eq!(v.len(), 16);
        let (_, body, c) = lookup(&format!("/v/{v}/js/app.js")).unwrap();
        assert_eq!(c, Caching::Immutable);
        assert_eq!(body, lookup("/js/app.js").unwrap().1);
        assert_eq!(lookup("/js/app.js").unwrap().2, Caching::Revalidate);
        assert!(
            lookup("/v/0000000000000000/js/app.js").is_none(),
            "another version"
        );
        assert!(lookup(&format!("/v/{v}")).is_none());
        let (_, index, c) = lookup("/").unwrap();
        assert_eq!(c, Caching::Revalidate);
        let index = std::str::from_utf8(index).unwrap();
        assert!(
            index.contains(&format!("src=\"/v/{v}/js/app.js\"")),
            "{index}"
        );
        assert!(
            !index.contains("\"/js/") && !index.contains("\"/css/"),
            "{index}"
        );
    }

    #[test]
    fn paths_map_to_files_with_their_content_types() {
        let (t, body, _) = lookup("/").unwrap();
        assert_eq!(t, "text/html; charset=utf-8");
        assert!(
            std::str::from_utf8(body)
                .unwrap()
                .contains("<title>Carpal</title>")
        );
        assert_eq!(
            lookup("/js/app.js").unwrap().0,
            "text/javascript; charset=utf-8"
        );
        assert_eq!(lookup("/css/app.css").unwrap().0, "text/css; charset=utf-8");
        assert_eq!(
            lookup("/vendor/uPlot.esm.js").unwrap().0,
            "text/javascript; charset=utf-8"
        );
        assert!(lookup("/nope.js").is_none());
        assert!(lookup("/js/../index.html").is_none());
        assert!(lookup("/api/v1/unknown").is_none());
    }
}
