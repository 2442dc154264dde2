//! Asking another robot's node (issue 15): an e-stop sent to any node reaches the robot's node
//! as `POST {node}/api/v1/estop`, with the caller's own credentials, and the answer is that
//! node's. HTTP/1.1 over TCP with hyper's client connection; `http://` node URLs only.

use axum::body::Bytes;
use axum::http::{HeaderMap, HeaderValue, Method, Request, StatusCode, header};
use http_body_util::{BodyExt, Full};
use std::time::Duration;

/// How long a relayed request may take, connection included.
pub const RELAY_TIMEOUT: Duration = Duration::from_secs(2);

/// `POST {base}{path}` with an empty body and the caller's `Authorization` and `Cookie`
/// headers: the status and body of the answer, or why there was none.
pub async fn post(
    base: &str,
    path: &str,
    caller: &HeaderMap,
) -> Result<(StatusCode, Bytes), String> {
    tokio::time::timeout(RELAY_TIMEOUT, post_now(base, path, caller))
        .await
        .map_err(|_| format!("no answer within {} s", RELAY_TIMEOUT.as_secs()))?
}

async fn post_now(
    base: &str,
    path: &str,
    caller: &HeaderMap,
) -> Result<(StatusCode, Bytes), String> {
    let authority = base
        .strip_prefix("http://")
        .ok_or_else(|| format!("{base}: only http:// node URLs are relayed to"))?
        .trim_end_matches('/');
    let stream = tokio::net::TcpStream::connect(authority)
        .await
        .map_err(|e| format!("cannot connect to {authority}: {e}"))?;
    let _ = stream.set_nodelay(true);
    let (mut send, conn) =
        hyper::client::conn::http1::handshake(hyper_util::rt::TokioIo::new(stream))
            .await
            .map_err(|e| format!("HTTP handshake with {authority}: {e}"))?;
    tokio::spawn(conn);
    let mut req = Request::builder()
        .method(Method::POST)
        .uri(path)
        .header(header::HOST, authority)
        .header(header::CONTENT_LENGTH, "0");
    for name in [header::AUTHORIZATION, header::COOKIE] {
        if let Some(v) = caller.get(&name) {
            req = req.header(name, v.clone());
        }
    }
    let req = req
        .header(header::CONNECTION, HeaderValue::from_static("close"))
        .body(Full::new(Bytes::new()))
        .map_err(|e| format!("request: {e}"))?;
    let res = send
        .send_request(req)
        .await
        .map_err(|e| format!("{authority}: {e}"))?;
    let status = res.status();
    let body = res
        .into_body()
        .collect()
        .await
        .map_err(|e| format!("{authority}: {e}"))?
        .to_bytes();
    Ok((status, body))
}
