//! A viewer client that opens the WebSocket and never reads, for measuring that a
//! stalled browser does not slow mapping:
//! `cargo run --release -p lislam-viewer --example stalled_client -- 127.0.0.1:8080 60`
//! (address, seconds to hold the connection).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]
use std::io::Write;
fn main() {
    let mut args = std::env::args().skip(1);
    let addr = args.next().unwrap_or_else(|| "127.0.0.1:8080".into());
    let seconds: u64 = args.next().map_or(60, |s| s.parse().expect("seconds"));
    let mut s = std::net::TcpStream::connect(&addr).expect("connect to the viewer");
    write!(
        s,
        "GET /ws HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    .unwrap();
    eprintln!("connected to {addr}; not reading for {seconds} s");
    std::thread::sleep(std::time::Duration::from_secs(seconds));
}
