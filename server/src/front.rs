//! The front thread (issue 11, defect 4): the HTTP server's acceptor, on its own thread with
//! its own current-thread tokio runtime, at real-time priority when permitted (SCHED_FIFO
//! [`PRIORITY`], below the control thread's 80; silently ordinary otherwise, as
//! [`crate::rt::clock::make_realtime`] does). It accepts every connection and speaks HTTP/1.1
//! on it with hyper. `POST /api/v1/estop` is handled right there, on this runtime; every other
//! request is handed to the main multi-thread runtime and its answer brought back. An API
//! flood therefore queues on the main runtime, and the e-stop does not queue behind it: it
//! waits only for this thread's share of the parsing. The live socket's reader runs here too
//! ([`spawn`]), so a WebSocket e-stop skips the queue as well.
//!
//! hyper's own answers to requests it cannot parse (400, 414 URI too long, 431 header fields
//! too large) have empty bodies; [`ProblemIo`] rewrites them into problem documents.

use axum::Router;
use axum::extract::ConnectInfo;
use axum::http::{Method, Request, Response};
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use std::convert::Infallible;
use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::OnceLock;
use std::task::{Context, Poll};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::sync::{mpsc, watch};
use tower::Service;

/// The front thread's SCHED_FIFO priority (the control thread has 80).
pub const PRIORITY: u8 = 70;

/// The route served on the front thread itself.
pub const ESTOP_PATH: &str = "/api/v1/estop";

static FRONT: OnceLock<tokio::runtime::Handle> = OnceLock::new();

/// Run `f` on the front thread's runtime (the current runtime when there is no front thread:
/// unit tests).
pub fn spawn<F>(f: F) -> tokio::task::JoinHandle<F::Output>
where
    F: Future + Send + 'static,
    F::Output: Send + 'static,
{
    match FRONT.get() {
        Some(h) => h.spawn(f),
        None => tokio::spawn(f),
    }
}

/// Resolves once `rx` holds true (or its sender is gone).
pub async fn until_true(rx: &mut watch::Receiver<bool>) {
    let _ = rx.wait_for(|&s| s).await;
}

/// The running front thread.
pub struct Front {
    stop: watch::Sender<bool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Front {
    /// Stop accepting, let every open connection finish its request (idle ones close), and
    /// join the thread.
    pub fn shutdown(mut self) {
        let _ = self.stop.send(true);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Whether the front thread got real-time priority.
fn make_front_realtime() -> bool {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let Ok(p) = PRIORITY.try_into() else {
        return false;
    };
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(p),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .is_ok()
}

/// Start the front thread on `listener`, serving `app`; requests other than the e-stop run on
/// `main`.
pub fn start(
    listener: std::net::TcpListener,
    app: Router,
    main: tokio::runtime::Handle,
) -> io::Result<Front> {
    listener.set_nonblocking(true)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let _ = FRONT.set(rt.handle().clone());
    let (stop, stopped) = watch::channel(false);
    let thread = std::thread::Builder::new()
        .name("carpal-front".into())
        .spawn(move || {
            let realtime = make_front_realtime();
            rt.block_on(async move {
                if !realtime {
                    tracing::debug!("the front thread runs without real-time priority");
                }
                match tokio::net::TcpListener::from_std(listener) {
                    Ok(l) => accept(l, app, main, stopped).await,
                    Err(e) => tracing::error!("cannot serve: {e}"),
                }
            });
        })?;
    Ok(Front {
        stop,
        thread: Some(thread),
    })
}

async fn accept(
    listener: tokio::net::TcpListener,
    app: Router,
    main: tokio::runtime::Handle,
    mut stopped: watch::Receiver<bool>,
) {
    // Each connection holds a clone; `recv` ends once every connection has.
    let (open, mut all_closed) = mpsc::channel::<()>(1);
    loop {
        tokio::select! {
            _ = until_true(&mut stopped) => break,
            r = listener.accept() => match r {
                Ok((stream, peer)) => {
                    let _ = stream.set_nodelay(true);
                    let conn = connection(stream, peer, app.clone(), main.clone(), stopped.clone());
                    let open = open.clone();
                    tokio::spawn(async move {
                        conn.await;
                        drop(open);
                    });
                }
                Err(e) => {
                    // Out of file descriptors, say: do not spin on it.
                    tracing::warn!("accept: {e}");
                    tokio::time::sleep(std::time::Duration::from_millis(10)).await;
                }
            },
        }
    }
    drop(listener);
    drop(open);
    let _ = all_closed.recv().await;
}

/// Aborts the task when dropped.
struct Abort<T>(tokio::task::JoinHandle<T>);

impl<T> Drop for Abort<T> {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// Whether `req` is an e-stop, served on the front thread: this robot's, or any robot's by
/// name (`/api/v1/robots/{name}/estop`, relayed to another robot's node from here).
fn is_estop<B>(req: &Request<B>) -> bool {
    let path = req.uri().path();
    req.method() == Method::POST
        && (path == ESTOP_PATH
            || path
                .strip_prefix("/api/v1/robots/")
                .and_then(|rest| rest.strip_suffix("/estop"))
                .is_some_and(|name| !name.is_empty() && !name.contains('/')))
}

async fn connection(
    stream: tokio::net::TcpStream,
    peer: SocketAddr,
    app: Router,
    main: tokio::runtime::Handle,
    mut stopped: watch::Receiver<bool>,
) {
    let svc = hyper::service::service_fn(move |req: Request<Incoming>| {
        let mut app = app.clone();
        let main = main.clone();
        async move {
            let mut req = req.map(axum::body::Body::new);
            req.extensions_mut().insert(ConnectInfo(peer));
            let res = if is_estop(&req) {
                // Here, on the front runtime, ahead of the main runtime's queue.
                app.call(req).await
            } else {
                // Cancelled with the connection, as a handler under axum::serve is: a client
                // gone mid-request leaves no work running (after shutdown, say).
                let mut task = Abort(main.spawn(async move { app.call(req).await }));
                match (&mut task.0).await {
                    Ok(r) => r,
                    Err(e) => {
                        use axum::response::IntoResponse;
                        Ok(
                            crate::api::error::ApiError::Internal(format!("handler: {e}"))
                                .into_response(),
                        )
                    }
                }
            };
            Ok::<Response<axum::body::Body>, Infallible>(res.unwrap_or_else(|e| match e {}))
        }
    });
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder.timer(TokioTimer::new());
    let conn = builder
        .serve_connection(TokioIo::new(ProblemIo::new(stream)), svc)
        .with_upgrades();
    tokio::pin!(conn);
    tokio::select! {
        _ = &mut conn => {}
        _ = until_true(&mut stopped) => {
            conn.as_mut().graceful_shutdown();
            let _ = conn.await;
        }
    }
}

/// A connection whose hyper-made error answers (a request hyper cannot parse: 400, 414, 431,
/// written with no body, after which hyper closes the connection) are rewritten into problem
/// documents. Everything else passes through untouched.
pub struct ProblemIo<T> {
    inner: T,
    /// A rewritten answer still to be written, and how much of it is.
    out: Option<(Vec<u8>, usize)>,
}

impl<T> ProblemIo<T> {
    /// Wrap a connection.
    pub fn new(inner: T) -> Self {
        ProblemIo { inner, out: None }
    }
}

/// If `buf` is one of hyper's bodiless parse-error answers, its problem document in full.
pub fn rewrite(buf: &[u8]) -> Option<Vec<u8>> {
    let (status, slug, title, detail) = if buf.starts_with(b"HTTP/1.1 414 ") {
        (
            414,
            "uri-too-long",
            "URI too long",
            "the request's URI is too long",
        )
    } else if buf.starts_with(b"HTTP/1.1 431 ") {
        (
            431,
            "header-fields-too-large",
            "Request header fields too large",
            "the request's header fields are too many or too large",
        )
    } else if buf.starts_with(b"HTTP/1.1 400 ") {
        (
            400,
            "malformed",
            "Malformed request",
            "the request is not valid HTTP/1.1",
        )
    } else {
        return None;
    };
    // The whole buffer is the head (no body), and it has no content type: hyper's, not ours.
    let head = std::str::from_utf8(buf).ok()?;
    if !head.ends_with("\r\n\r\n") || head.matches("\r\n\r\n").count() != 1 {
        return None;
    }
    let lower = head.to_ascii_lowercase();
    if lower.contains("\r\ncontent-type:") || lower.contains("\r\ntransfer-encoding:") {
        return None;
    }
    if !lower.contains("\r\ncontent-length: 0\r\n") {
        return None;
    }
    let body = serde_json::json!({
        "type": format!("urn:carpal:problem:{slug}"),
        "title": title,
        "status": status,
        "detail": detail,
    })
    .to_string();
    let reason = head.lines().next()?;
    Some(
        format!(
            "{reason}\r\ncontent-type: application/problem+json\r\ncache-control: no-store\r\n\
             connection: close\r\ncontent-length: {}\r\n\r\n{body}",
            body.len()
        )
        .into_bytes(),
    )
}

impl<T: AsyncWrite + Unpin> ProblemIo<T> {
    /// Write out a pending rewritten answer.
    fn poll_out(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        while let Some((bytes, done)) = self.out.as_mut() {
            if *done == bytes.len() {
                self.out = None;
                break;
            }
            let n = std::task::ready!(Pin::new(&mut self.inner).poll_write(cx, &bytes[*done..]))?;
            if n == 0 {
                return Poll::Ready(Err(io::ErrorKind::WriteZero.into()));
            }
            *done += n;
        }
        Poll::Ready(Ok(()))
    }
}

impl<T: AsyncRead + Unpin> AsyncRead for ProblemIo<T> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_read(cx, buf)
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for ProblemIo<T> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        std::task::ready!(self.poll_out(cx))?;
        if let Some(bytes) = rewrite(buf) {
            self.out = Some((bytes, 0));
            // Taken whole; what this call cannot write, the next calls (flush, shutdown) do.
            let _ = self.poll_out(cx);
            return Poll::Ready(Ok(buf.len()));
        }
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        std::task::ready!(self.poll_out(cx))?;
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        std::task::ready!(self.poll_out(cx))?;
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hypers_bodiless_error_answers_become_problem_documents_and_nothing_else_changes() {
        let hyper_431 =
            b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 0\r\ndate: x\r\n\r\n";
        let out = String::from_utf8(rewrite(hyper_431).unwrap()).unwrap();
        let (head, body) = out.split_once("\r\n\r\n").unwrap();
        assert!(head.starts_with("HTTP/1.1 431 Request Header Fields Too Large\r\n"));
        assert!(head.contains("content-type: application/problem+json"));
        assert!(head.contains(&format!("content-length: {}", body.len())));
        let p: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(p["status"], 431);
        assert_eq!(p["type"], "urn:carpal:problem:header-fields-too-large");
        // Ours (a body, a content type) and every other answer pass through.
        let ours = b"HTTP/1.1 400 Bad Request\r\ncontent-type: application/problem+json\r\ncontent-length: 2\r\n\r\n{}";
        assert!(rewrite(ours).is_none());
        assert!(rewrite(b"HTTP/1.1 200 OK\r\ncontent-length: 0\r\n\r\n").is_none());
        assert!(rewrite(b"HTTP/1.1 414 URI Too Long\r\ncontent-length: 0\r\n\r\n").is_some());
    }
}
