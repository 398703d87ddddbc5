//! `don view FILE`: a local web page over a pipeline's (or a suite's)
//! cache: the DAG with each stage fresh or stale and why (the words of
//! `don status`), params, timings, digests and pictures, and the
//! descriptor explorer over `describe` artifacts (the page computes
//! distances itself from their float16 files, so `don` links no libtorch);
//! training curves, live from a running stage's scratch rows
//! (`kind::LIVE_STEPS`); for a suite, its comparison (`comparison::comparison`).
//!
//! Bound to 127.0.0.1 only. Every URL starts with a random token printed
//! with the URL, so other local users cannot read the cache: a request
//! without it is refused (403). The token is checked in one place
//! ([`guard`], in front of the router), so a route cannot forget it. Files are served only from published
//! artifacts, by key and relative path (no `..`, symlinks resolved and
//! checked to stay inside the artifact); anything else is 404.

mod model;

pub use model::true_match;

use crate::cache::Cache;
use crate::error::{Error, Result};
use crate::kind::Registry;
use axum::Router;
use axum::extract::{Path as UrlPath, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

/// The page: one file, its script and style inline (no framework, nothing fetched from elsewhere).
const PAGE: &str = include_str!("page.html");

/// three.js 0.170.0 (MIT, `vendor/LICENSE-three.txt`), from npm (`npm pack three@0.170.0`:
/// `build/three.module.min.js`, `examples/jsm/loaders/PLYLoader.js`, `examples/jsm/controls/OrbitControls.js`),
/// committed and compiled into `don`, so the mesh viewer needs no network at run time.
const VENDOR: [(&str, &str); 3] = [
    ("three.module.min.js", include_str!("vendor/three.module.min.js")),
    ("PLYLoader.js", include_str!("vendor/PLYLoader.js")),
    ("OrbitControls.js", include_str!("vendor/OrbitControls.js")),
];

pub struct Viewer {
    pub file: PathBuf,
    pub registry: Registry,
    pub cache: Cache,
    pub token: String,
}

type Shared = Arc<Viewer>;

/// A fresh token: 128 bits from the OS's generator, as hex.
pub fn new_token() -> String {
    use rand::TryRngCore;
    let mut b = [0u8; 16];
    rand::rngs::OsRng.try_fill_bytes(&mut b).expect("the OS's random generator");
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Serve until interrupted; `ready` gets the URL once the port is bound.
pub fn serve(viewer: Viewer, port: u16, ready: impl FnOnce(&str)) -> Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_io().build()?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(("127.0.0.1", port)).await.map_err(|e| {
            Error::usage_with_help(
                format!("cannot listen on 127.0.0.1:{port}: {e}"),
                "pick another --port, or 0 for any free one",
            )
        })?;
        let addr = listener.local_addr()?;
        let url = format!("http://{addr}/{}/", viewer.token);
        ready(&url);
        let state: Shared = Arc::new(viewer);
        // The guard is the last layer: it wraps every route above and the fallback, so each
        // request, routed or not, passes the token check before any handler runs.
        let app = Router::new()
            .route("/{token}/", get(page))
            .route("/{token}/api/pipeline", get(pipeline))
            .route("/{token}/api/truth", get(truth))
            .route("/{token}/file/{key}/{*rel}", get(file))
            .route("/{token}/png8/{key}/{*rel}", get(png8))
            .route("/{token}/live/{key}", get(live))
            .route("/{token}/vendor/{name}", get(vendor))
            .fallback(|| async { not_found() })
            .layer(axum::middleware::from_fn_with_state(state.clone(), guard))
            .with_state(state);
        axum::serve(listener, app).await?;
        Ok(())
    })
}

fn not_found() -> Response {
    (StatusCode::NOT_FOUND, "not found\n").into_response()
}

/// The token, compared without an early exit (timing would tell its prefix).
fn same_token(s: &Viewer, token: &str) -> bool {
    let (a, b) = (s.token.as_bytes(), token.as_bytes());
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// A request whose path does not start with `/TOKEN/` is refused (403) before its handler.
async fn guard(
    State(s): State<Shared>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let path = req.uri().path();
    let token = path.strip_prefix('/').and_then(|p| p.split_once('/')).map_or("", |(t, _)| t);
    if !same_token(&s, token) {
        return (StatusCode::FORBIDDEN, "refused: this URL needs the token `don view` printed\n")
            .into_response();
    }
    next.run(req).await
}

async fn page() -> Response {
    (
        [(header::CONTENT_TYPE, "text/html; charset=utf-8"), (header::CACHE_CONTROL, "no-store")],
        PAGE,
    )
        .into_response()
}

async fn pipeline(State(s): State<Shared>) -> Response {
    let s2 = s.clone();
    match tokio::task::spawn_blocking(move || model::pipeline_json(&s2)).await {
        Ok(Ok(v)) => (
            [(header::CONTENT_TYPE, "application/json"), (header::CACHE_CONTROL, "no-store")],
            v.to_string(),
        )
            .into_response(),
        Ok(Err(e)) => (StatusCode::UNPROCESSABLE_ENTITY, format!("{e}\n")).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, format!("{e}\n")).into_response(),
    }
}

/// The file `rel` inside published artifact `key`, or none (404) if that is not exactly what it names.
pub fn artifact_file(cache: &Cache, key: &str, rel: &str) -> Option<PathBuf> {
    file_under(&cache.artifact_path(plain_key(key)?), rel)
}

/// The step rows a stage computing `key` has written so far (`kind::LIVE_STEPS` in its scratch folder).
pub fn live_file(cache: &Cache, key: &str) -> Option<PathBuf> {
    file_under(&cache.scratch_path(plain_key(key)?), crate::kind::LIVE_STEPS)
}

fn plain_key(key: &str) -> Option<&str> {
    (key.len() == 64 && key.bytes().all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase()))
        .then_some(key)
}

/// `root/rel` if `rel` is plain (no `..`, not absolute) and, symlinks resolved, a file inside `root`.
fn file_under(root: &Path, rel: &str) -> Option<PathBuf> {
    let rel = Path::new(rel);
    if rel.as_os_str().is_empty() || !rel.components().all(|c| matches!(c, Component::Normal(_))) {
        return None;
    }
    let root = std::fs::canonicalize(root).ok()?;
    let path = std::fs::canonicalize(root.join(rel)).ok()?;
    (path.starts_with(&root) && path.is_file()).then_some(path)
}

async fn vendor(UrlPath((_token, name)): UrlPath<(String, String)>) -> Response {
    match VENDOR.iter().find(|(n, _)| *n == name) {
        Some((_, js)) => (
            [
                (header::CONTENT_TYPE, "text/javascript; charset=utf-8"),
                (header::CACHE_CONTROL, "private, max-age=86400"),
            ],
            *js,
        )
            .into_response(),
        None => not_found(),
    }
}

fn content_type(p: &Path) -> &'static str {
    match p.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "png" => "image/png",
        "json" => "application/json",
        "csv" | "txt" | "ply" | "log" => "text/plain; charset=utf-8",
        _ => "application/octet-stream",
    }
}

async fn file(
    State(s): State<Shared>,
    UrlPath((_token, key, rel)): UrlPath<(String, String, String)>,
) -> Response {
    let Some(path) = artifact_file(&s.cache, &key, &rel) else { return not_found() };
    match tokio::fs::read(&path).await {
        // Published artifacts never change under a key: the browser may keep them.
        Ok(bytes) => (
            [
                (header::CONTENT_TYPE, content_type(&path)),
                (header::CACHE_CONTROL, "private, max-age=86400, immutable"),
            ],
            bytes,
        )
            .into_response(),
        Err(_) => not_found(),
    }
}

/// The step rows of a stage being computed, as far as they are written (never cached:
/// it grows, and is gone once the artifact is published).
async fn live(
    State(s): State<Shared>,
    UrlPath((_token, key)): UrlPath<(String, String)>,
) -> Response {
    let Some(path) = live_file(&s.cache, &key) else { return not_found() };
    match tokio::fs::read(&path).await {
        Ok(bytes) => (
            [
                (header::CONTENT_TYPE, "text/plain; charset=utf-8"),
                (header::CACHE_CONTROL, "no-store"),
            ],
            bytes,
        )
            .into_response(),
        Err(_) => not_found(),
    }
}

/// A 16-bit PNG (depth, masks) made visible: 8-bit grey, stretched from its
/// smallest to its largest non-zero value (0, "nothing", stays black).
async fn png8(
    State(s): State<Shared>,
    UrlPath((_token, key, rel)): UrlPath<(String, String, String)>,
) -> Response {
    let Some(path) = artifact_file(&s.cache, &key, &rel) else { return not_found() };
    let made = tokio::task::spawn_blocking(move || model::visible_png(&path)).await;
    match made {
        Ok(Ok(bytes)) => (
            [
                (header::CONTENT_TYPE, "image/png"),
                (header::CACHE_CONTROL, "private, max-age=86400, immutable"),
            ],
            bytes,
        )
            .into_response(),
        _ => not_found(),
    }
}

#[derive(serde::Deserialize)]
struct TruthQuery {
    /// A describe artifact, its frames by index in its index.json.
    key: String,
    a: usize,
    b: usize,
    x: u32,
    y: u32,
}

async fn truth(State(s): State<Shared>, Query(q): Query<TruthQuery>) -> Response {
    let s2 = s.clone();
    match tokio::task::spawn_blocking(move || {
        model::true_match(&s2.registry, &s2.cache, &q.key, q.a, q.b, q.x, q.y)
    })
    .await
    {
        Ok(Some(v)) => {
            ([(header::CONTENT_TYPE, "application/json")], v.to_string()).into_response()
        }
        _ => not_found(),
    }
}
