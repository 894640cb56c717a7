//! A TCP relay between a client and a server on loopback, for faults no real network here
//! has (`tc netem` does not exist): a slow link (bytes per second, client to server), or
//! one cut on demand.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

/// A running relay to `target`, listening on its own loopback port.
pub struct Relay {
    port: u16,
    stopped: Arc<AtomicBool>,
    /// Bytes per second client → server (0: no limit).
    rate: Arc<AtomicU64>,
}

fn pump(mut from: TcpStream, mut to: TcpStream, rate: Arc<AtomicU64>, stopped: Arc<AtomicBool>) {
    let mut buf = vec![0u8; 16 << 10];
    loop {
        if stopped.load(Ordering::SeqCst) {
            break;
        }
        let n = match from.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        if to.write_all(&buf[..n]).is_err() {
            break;
        }
        let r = rate.load(Ordering::SeqCst);
        if r > 0 {
            std::thread::sleep(Duration::from_secs_f64(n as f64 / r as f64));
        }
    }
    let _ = to.shutdown(std::net::Shutdown::Both);
    let _ = from.shutdown(std::net::Shutdown::Both);
}

impl Relay {
    /// Relays connections on a free port to `target`, client → server at most
    /// `bytes_per_s` (0: unlimited).
    pub fn start(target: SocketAddr, bytes_per_s: u64) -> Relay {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
        let port = listener.local_addr().expect("addr").port();
        let stopped = Arc::new(AtomicBool::new(false));
        let rate = Arc::new(AtomicU64::new(bytes_per_s));
        let (s, r) = (stopped.clone(), rate.clone());
        std::thread::spawn(move || {
            for client in listener.incoming() {
                if s.load(Ordering::SeqCst) {
                    break;
                }
                let Ok(client) = client else { continue };
                let Ok(server) = TcpStream::connect(target) else { continue };
                let (c2, s2) = match (client.try_clone(), server.try_clone()) {
                    (Ok(c), Ok(v)) => (c, v),
                    _ => continue,
                };
                let (up_rate, stop_a, stop_b) = (r.clone(), s.clone(), s.clone());
                std::thread::spawn(move || pump(client, server, up_rate, stop_a));
                std::thread::spawn(move || pump(s2, c2, Arc::new(AtomicU64::new(0)), stop_b));
            }
        });
        Relay { port, stopped, rate }
    }

    /// The relay's port on 127.0.0.1.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Changes the client → server limit (0: unlimited) for bytes from now on.
    pub fn set_rate(&self, bytes_per_s: u64) {
        self.rate.store(bytes_per_s, Ordering::SeqCst);
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stopped.store(true, Ordering::SeqCst);
        // Wake the accept loop.
        let _ = TcpStream::connect(("127.0.0.1", self.port));
    }
}
