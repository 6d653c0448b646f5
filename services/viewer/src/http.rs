//! The built-in web page and its JSON/binary API, over a small HTTP/1.1 server.
//!
//! GET (and HEAD) only; one request per connection (`Connection: close`); a request head larger
//! than 16 KiB or slower than 5 s is refused. The page and its script are compiled into the
//! binary. Routes: `/` (the page), `/viewer.js`, `/api/state`, `/api/mesh`, `/api/mesh/blocks?since=V`, `/api/points`,
//! `/api/image` (latest RGB image; 404 before the first), `/healthz`.

use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio_util::sync::CancellationToken;

use crate::Shared;

const INDEX_HTML: &str = include_str!("../web/index.html");
const VIEWER_JS: &str = include_str!("../web/viewer.js");
const MAX_HEAD: usize = 16 * 1024;
const READ_TIMEOUT: Duration = Duration::from_secs(5);

struct Reply {
    status: u16,
    content_type: &'static str,
    body: Vec<u8>,
}

impl Reply {
    fn ok(content_type: &'static str, body: impl Into<Vec<u8>>) -> Self {
        Self {
            status: 200,
            content_type,
            body: body.into(),
        }
    }
    fn error(status: u16, message: &str) -> Self {
        Self {
            status,
            content_type: "text/plain; charset=utf-8",
            body: format!("{message}\n").into_bytes(),
        }
    }
}

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        404 => "Not Found",
        405 => "Method Not Allowed",
        408 => "Request Timeout",
        431 => "Request Header Fields Too Large",
        _ => "Internal Server Error",
    }
}

/// Serves the page until `shutdown`.
pub async fn serve(shared: Arc<Shared>, listener: TcpListener, shutdown: CancellationToken) {
    loop {
        let accepted = tokio::select! {
            _ = shutdown.cancelled() => return,
            a = listener.accept() => a,
        };
        match accepted {
            Ok((stream, peer)) => {
                let shared = shared.clone();
                tokio::spawn(async move {
                    if let Err(e) = handle(shared, stream).await {
                        tracing::debug!(%peer, error = %e, "HTTP connection ended with an error");
                    }
                });
            }
            Err(e) => {
                tracing::warn!(error = %e, "HTTP listener: accept failed");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

/// Reads a request head (up to the blank line).
async fn read_head(stream: &mut TcpStream) -> Result<String, Reply> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    loop {
        let n = match tokio::time::timeout(READ_TIMEOUT, stream.read(&mut chunk)).await {
            Err(_) => return Err(Reply::error(408, "request head not received in time")),
            Ok(Err(_)) | Ok(Ok(0)) => {
                return Err(Reply::error(400, "connection closed mid-request"));
            }
            Ok(Ok(n)) => n,
        };
        buf.extend_from_slice(&chunk[..n]);
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            buf.truncate(end);
            return String::from_utf8(buf)
                .map_err(|_| Reply::error(400, "request head is not UTF-8"));
        }
        if buf.len() > MAX_HEAD {
            return Err(Reply::error(431, "request head larger than 16 KiB"));
        }
    }
}

async fn handle(shared: Arc<Shared>, mut stream: TcpStream) -> std::io::Result<()> {
    let (reply, head_only) = match read_head(&mut stream).await {
        Err(r) => (r, false),
        Ok(head) => {
            let line = head.lines().next().unwrap_or_default();
            let mut parts = line.split(' ');
            match (parts.next(), parts.next(), parts.next()) {
                (Some(method @ ("GET" | "HEAD")), Some(target), Some(v))
                    if v.starts_with("HTTP/1") =>
                {
                    let (path, query) = target.split_once('?').unwrap_or((target, ""));
                    (route(&shared, path, query), method == "HEAD")
                }
                (Some(_), Some(_), Some(v)) if v.starts_with("HTTP/1") => {
                    (Reply::error(405, "only GET and HEAD"), false)
                }
                _ => (Reply::error(400, "malformed request line"), false),
            }
        }
    };
    let head = format!(
        "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
        reply.status,
        reason(reply.status),
        reply.content_type,
        reply.body.len()
    );
    stream.write_all(head.as_bytes()).await?;
    if !head_only {
        stream.write_all(&reply.body).await?;
    }
    stream.shutdown().await
}

/// The value of `key` in a query string (`a=1&b=2`).
fn query_value<'a>(query: &'a str, key: &str) -> Option<&'a str> {
    query
        .split('&')
        .filter_map(|kv| kv.split_once('='))
        .find(|(k, _)| *k == key)
        .map(|(_, v)| v)
}

fn route(shared: &Shared, path: &str, query: &str) -> Reply {
    shared
        .requests
        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    match path {
        "/" | "/index.html" => Reply::ok("text/html; charset=utf-8", INDEX_HTML),
        "/viewer.js" => Reply::ok("text/javascript; charset=utf-8", VIEWER_JS),
        "/healthz" => Reply::ok("text/plain; charset=utf-8", "ok\n"),
        "/api/state" => {
            let counters = shared.counters();
            let doc = {
                let e = shared.lock();
                egovox_viz::web::state_json(e.view(), counters, egovox_bus::wall_clock_ns())
            };
            Reply::ok("application/json", doc.to_string())
        }
        "/api/mesh" => Reply::ok(
            "application/octet-stream",
            egovox_viz::web::mesh_bytes(shared.lock().view()),
        ),
        "/api/mesh/blocks" => match query_value(query, "since").map(str::parse::<u64>) {
            None => Reply::ok(
                "application/octet-stream",
                egovox_viz::web::mesh_blocks_bytes(shared.lock().view(), 0),
            ),
            Some(Ok(since)) => Reply::ok(
                "application/octet-stream",
                egovox_viz::web::mesh_blocks_bytes(shared.lock().view(), since),
            ),
            Some(Err(_)) => Reply::error(400, "since must be a mesh version (an integer)"),
        },
        "/api/points" => Reply::ok(
            "application/octet-stream",
            egovox_viz::web::points_bytes(shared.lock().view()),
        ),
        "/api/image" => {
            let image = shared.lock().view().image().cloned();
            match image.map(|i| i.compressed()) {
                None => Reply::error(404, "no image yet"),
                Some(Err(e)) => Reply::error(500, &e),
                Some(Ok((format, data))) => Reply::ok(
                    if format == "jpeg" {
                        "image/jpeg"
                    } else {
                        "image/png"
                    },
                    data.as_ref().clone(),
                ),
            }
        }
        _ => Reply::error(404, "not found"),
    }
}
