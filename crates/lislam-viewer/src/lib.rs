//! Watch the map being built: a page served by the binary itself (assets embedded, no
//! CDN, no build step) and one WebSocket of incremental updates.
//!
//! The mapping loop owns a [`Viewer`] and calls its `publish_*` methods; they never
//! wait for a browser. Map tiles (64 x 64 cells, one byte each) carry a version; every
//! client remembers the newest version it has, so a client that falls behind simply
//! receives the union of what changed when it catches up (coalesced), and a client that
//! joins late starts from version 0: the full map first. A dropped client costs
//! nothing: its task ends with its socket.

pub mod protocol;

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::State as AxumState;
use axum::http::{header, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use lislam_core::grid::TILE_SIZE;
use lislam_core::{CellIndex, Point2, Pose2, ProbabilityGrid};
use protocol::{encode_tile, tile_message, tile_of, StateMessage, Status, TileKey};
use std::collections::{HashMap, HashSet};
use std::net::SocketAddr;
use std::sync::{mpsc, Arc, Mutex, RwLock};
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// The page, embedded in the binary.
const INDEX_HTML: &str = include_str!("../assets/index.html");

/// Errors starting the viewer.
#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    /// The address could not be bound.
    #[error("cannot listen on {addr}: {source} (is another lislam viewer running? pick another port with --view 127.0.0.1:PORT)")]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// The cause.
        source: std::io::Error,
    },
    /// The server's runtime could not start.
    #[error("cannot start the viewer's server: {0}")]
    Runtime(std::io::Error),
}

/// What a user asked for with the page's buttons.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Write the map and trajectory now.
    Save,
    /// Pause a log replay, or resume it.
    TogglePause,
}

#[derive(Debug, Clone)]
struct Tile {
    version: u64,
    data: Arc<Vec<u8>>,
}

#[derive(Debug, Default)]
struct Shared {
    version: u64,
    resolution: f64,
    tiles: HashMap<TileKey, Tile>,
    pose: Option<Pose2>,
    scan: Vec<[f32; 2]>,
    trajectory: Vec<[f32; 2]>,
    trajectory_epoch: u64,
    status: Status,
}

struct ServerState {
    shared: Arc<RwLock<Shared>>,
    changed: watch::Receiver<u64>,
    commands: Mutex<mpsc::Sender<Command>>,
    title: String,
}

/// Options of the viewer.
#[derive(Debug, Clone)]
pub struct ViewOptions {
    /// Where to listen. Default 127.0.0.1:8080 (this machine only; binding another
    /// address is the user's explicit choice).
    pub addr: SocketAddr,
    /// Updates sent at most this often (Hz). Default 10.
    pub rate: f64,
    /// Shown in the page's title.
    pub title: String,
}

impl Default for ViewOptions {
    fn default() -> Self {
        Self {
            addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            rate: 10.0,
            title: "lislam".into(),
        }
    }
}

/// The running viewer, owned by the mapping loop.
pub struct Viewer {
    shared: Arc<RwLock<Shared>>,
    notify: watch::Sender<u64>,
    commands: mpsc::Receiver<Command>,
    addr: SocketAddr,
    dirty: HashSet<TileKey>,
    min_interval: Duration,
    last_flush: Option<Instant>,
    pending_pose: Option<(Pose2, Vec<[f32; 2]>, Status)>,
    _server: std::thread::JoinHandle<()>,
}

impl std::fmt::Debug for Viewer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Viewer").field("addr", &self.addr).finish()
    }
}

impl Viewer {
    /// Binds `options.addr` and serves the page on a thread of its own.
    pub fn start(options: ViewOptions) -> Result<Self, ViewerError> {
        let listener =
            std::net::TcpListener::bind(options.addr).map_err(|source| ViewerError::Bind {
                addr: options.addr,
                source,
            })?;
        listener
            .set_nonblocking(true)
            .map_err(ViewerError::Runtime)?;
        let addr = listener.local_addr().map_err(ViewerError::Runtime)?;
        let shared = Arc::new(RwLock::new(Shared::default()));
        let (notify, changed) = watch::channel(0u64);
        let (tx, commands) = mpsc::channel();
        let state = Arc::new(ServerState {
            shared: shared.clone(),
            changed,
            commands: Mutex::new(tx),
            title: options.title.clone(),
        });
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .map_err(ViewerError::Runtime)?;
        let server = std::thread::Builder::new()
            .name("lislam-viewer".into())
            .spawn(move || {
                runtime.block_on(async move {
                    let app = Router::new()
                        .route("/", get(index))
                        .route("/ws", get(socket))
                        .route("/api/save", post(save))
                        .route("/api/pause", post(pause))
                        .with_state(state);
                    match tokio::net::TcpListener::from_std(listener) {
                        Ok(l) => {
                            if let Err(e) = axum::serve(l, app).await {
                                tracing::error!("viewer stopped: {e}");
                            }
                        }
                        Err(e) => tracing::error!("viewer cannot listen: {e}"),
                    }
                });
            })
            .map_err(ViewerError::Runtime)?;
        let rate = if options.rate > 0.0 {
            options.rate
        } else {
            10.0
        };
        Ok(Self {
            shared,
            notify,
            commands,
            addr,
            dirty: HashSet::new(),
            min_interval: Duration::from_secs_f64(1.0 / rate),
            last_flush: None,
            pending_pose: None,
            _server: server,
        })
    }

    /// The address actually bound.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The page's address.
    pub fn url(&self) -> String {
        format!("http://{}/", self.addr)
    }

    /// Notes map cells that changed; their tiles go out with the next flush.
    pub fn map_changed(&mut self, changed: &[CellIndex]) {
        self.dirty.extend(changed.iter().map(|c| tile_of(*c)));
    }

    /// Replaces the whole map (after loop closure moved the past).
    pub fn replace_map(&mut self, grid: &ProbabilityGrid) {
        let keys: Vec<TileKey> = grid
            .tiles()
            .map(|(t, _)| {
                let o = lislam_core::grid::TiledGrid::<f32>::tile_origin(t);
                tile_of(o)
            })
            .collect();
        if let Ok(mut s) = self.shared.write() {
            s.tiles.clear();
        }
        self.dirty.clear();
        self.dirty.extend(keys);
        self.flush(grid, true);
    }

    /// The latest pose, the scan's points (world frame) and the status line.
    pub fn set_pose(&mut self, pose: Pose2, scan: &[Point2], status: Status) {
        let scan = scan.iter().map(|p| [p.x as f32, p.y as f32]).collect();
        self.pending_pose = Some((pose, scan, status));
    }

    /// Appends a pose to the trajectory.
    pub fn push_trajectory(&mut self, pose: Pose2) {
        if let Ok(mut s) = self.shared.write() {
            s.trajectory.push([pose.x as f32, pose.y as f32]);
        }
    }

    /// Replaces the trajectory (loop closure moved it).
    pub fn replace_trajectory(&mut self, poses: impl IntoIterator<Item = Pose2>) {
        if let Ok(mut s) = self.shared.write() {
            s.trajectory = poses
                .into_iter()
                .map(|p| [p.x as f32, p.y as f32])
                .collect();
            s.trajectory_epoch += 1;
        }
    }

    /// Sends what changed if the last update is old enough (or `force`); never waits
    /// for a client.
    pub fn flush(&mut self, grid: &ProbabilityGrid, force: bool) {
        let due = self
            .last_flush
            .is_none_or(|t| t.elapsed() >= self.min_interval);
        if !(due || force) {
            return;
        }
        self.last_flush = Some(Instant::now());
        let encoded: Vec<(TileKey, Vec<u8>)> = self
            .dirty
            .drain()
            .map(|k| (k, encode_tile(grid, k)))
            .collect();
        let Ok(mut s) = self.shared.write() else {
            return;
        };
        s.version += 1;
        let version = s.version;
        s.resolution = grid.limits().resolution();
        for (k, data) in encoded {
            s.tiles.insert(
                k,
                Tile {
                    version,
                    data: Arc::new(data),
                },
            );
        }
        if let Some((pose, scan, status)) = self.pending_pose.take() {
            s.pose = Some(pose);
            s.scan = scan;
            s.status = status;
        }
        drop(s);
        self.notify.send_replace(version);
    }

    /// A button the user pressed, if any.
    pub fn poll_command(&self) -> Option<Command> {
        self.commands.try_recv().ok()
    }
}

async fn index(AxumState(state): AxumState<Arc<ServerState>>) -> Response {
    let page = INDEX_HTML.replace("{{TITLE}}", &html_escape(&state.title));
    ([(header::CACHE_CONTROL, "no-store")], Html(page)).into_response()
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

async fn save(AxumState(state): AxumState<Arc<ServerState>>) -> StatusCode {
    command(&state, Command::Save)
}

async fn pause(AxumState(state): AxumState<Arc<ServerState>>) -> StatusCode {
    command(&state, Command::TogglePause)
}

fn command(state: &ServerState, c: Command) -> StatusCode {
    match state.commands.lock().map(|tx| tx.send(c)) {
        Ok(Ok(())) => StatusCode::NO_CONTENT,
        _ => StatusCode::SERVICE_UNAVAILABLE,
    }
}

async fn socket(ws: WebSocketUpgrade, AxumState(state): AxumState<Arc<ServerState>>) -> Response {
    ws.on_upgrade(move |socket| serve_client(socket, state))
}

/// One client: everything newer than what it has, then wait for the next change.
async fn serve_client(mut socket: WebSocket, state: Arc<ServerState>) {
    let mut changed = state.changed.clone();
    let mut have = 0u64;
    let mut epoch = u64::MAX;
    let mut sent_points = 0usize;
    loop {
        let (tiles, text, newest) = {
            let Ok(s) = state.shared.read() else {
                return;
            };
            let tiles: Vec<(TileKey, Arc<Vec<u8>>)> = s
                .tiles
                .iter()
                .filter(|(_, t)| t.version > have)
                .map(|(k, t)| (*k, t.data.clone()))
                .collect();
            let reset = epoch != s.trajectory_epoch;
            let from = if reset {
                0
            } else {
                sent_points.min(s.trajectory.len())
            };
            let message = StateMessage {
                version: s.version,
                resolution: s.resolution,
                tile_size: TILE_SIZE,
                pose: s.pose.map(|p| [p.x, p.y, p.theta]),
                scan: &s.scan,
                trajectory_reset: reset,
                trajectory: &s.trajectory[from..],
                status: &s.status,
            };
            epoch = s.trajectory_epoch;
            sent_points = s.trajectory.len();
            (
                tiles,
                serde_json::to_string(&message).unwrap_or_default(),
                s.version,
            )
        };
        for (k, data) in tiles {
            if socket
                .send(Message::Binary(tile_message(k, &data).into()))
                .await
                .is_err()
            {
                return;
            }
        }
        if socket.send(Message::Text(text.into())).await.is_err() {
            return;
        }
        have = newest;
        // Wait for a change; a closed page ends the task.
        tokio::select! {
            r = changed.changed() => if r.is_err() { return },
            m = socket.recv() => match m {
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => return,
                _ => {}
            },
        }
    }
}
