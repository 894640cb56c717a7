//! A fault-injecting TCP relay between a client and a server on loopback, for the faults
//! no real network here has (`tc netem` does not exist): added latency with jitter, a
//! stall of a set length (a Wi-Fi dropout: bytes wait, then arrive in order), a cut of
//! every open connection, refused connections (a laptop closed), and a bandwidth cap.
//! Each can be changed while the relay runs, so a test scripts them against its clock.
//!
//! Each direction of each connection is a reader thread and a writer thread with a
//! bounded queue of chunks between them: the reader stamps a chunk with when it may be
//! delivered, the writer holds it until then (and past any stall), so order is kept, and
//! a full queue stops the reader, which pushes back on the sender as a slow link does.

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Chunks waiting in one direction of a connection at most.
const QUEUE: usize = 256;

/// Which way bytes go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Client to server.
    Up,
    /// Server to client.
    Down,
}

/// What the relay does to bytes now.
#[derive(Debug, Default)]
struct Faults {
    /// Bytes per second, per direction (0: no cap).
    rate_up: AtomicU64,
    rate_down: AtomicU64,
    /// Added latency and its jitter (uniform in ±jitter), microseconds.
    latency_us: AtomicU64,
    jitter_us: AtomicU64,
    /// No byte is delivered before this.
    stalled_until: Mutex<Option<Instant>>,
    /// New connections are closed at once.
    refusing: AtomicBool,
    /// The relay is shutting down.
    stopped: AtomicBool,
    /// Live connections' sockets, for a cut.
    live: Mutex<Vec<TcpStream>>,
    /// Bytes delivered, per direction.
    delivered_up: AtomicU64,
    delivered_down: AtomicU64,
    /// Connections accepted.
    connections: AtomicU64,
}

impl Faults {
    fn rate(&self, d: Direction) -> u64 {
        match d {
            Direction::Up => self.rate_up.load(Ordering::SeqCst),
            Direction::Down => self.rate_down.load(Ordering::SeqCst),
        }
    }

    fn stall_end(&self) -> Option<Instant> {
        self.stalled_until.lock().map_or(None, |s| *s)
    }
}

/// A running relay to `target`, listening on its own loopback port.
pub struct Relay {
    port: u16,
    faults: Arc<Faults>,
}

/// A small deterministic generator for the jitter.
struct XorShift(u64);

impl XorShift {
    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Reads chunks and stamps each with the earliest time it may be delivered (never before
/// the one before it).
fn read_side(
    mut from: TcpStream,
    queue: SyncSender<(Instant, Vec<u8>)>,
    faults: Arc<Faults>,
    seed: u64,
) {
    let mut rng = XorShift(seed | 1);
    let mut buf = vec![0u8; 16 << 10];
    let mut last_due = Instant::now();
    loop {
        let n = match from.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        let latency = faults.latency_us.load(Ordering::SeqCst) as f64;
        let jitter = faults.jitter_us.load(Ordering::SeqCst) as f64;
        let delay_us = (latency + jitter * (2.0 * rng.unit() - 1.0)).max(0.0);
        let due = (Instant::now() + Duration::from_micros(delay_us as u64)).max(last_due);
        last_due = due;
        if queue.send((due, buf[..n].to_vec())).is_err() {
            break;
        }
    }
}

/// Delivers chunks at their time, after any stall, within the bandwidth cap.
fn write_side(
    mut to: TcpStream,
    queue: Receiver<(Instant, Vec<u8>)>,
    faults: Arc<Faults>,
    direction: Direction,
) {
    for (due, chunk) in queue.iter() {
        loop {
            let now = Instant::now();
            let until = faults.stall_end().filter(|s| *s > now).map_or(due, |s| s.max(due));
            if until <= now {
                break;
            }
            std::thread::sleep((until - now).min(Duration::from_millis(20)));
        }
        if faults.stopped.load(Ordering::SeqCst) || to.write_all(&chunk).is_err() {
            break;
        }
        let counter = match direction {
            Direction::Up => &faults.delivered_up,
            Direction::Down => &faults.delivered_down,
        };
        counter.fetch_add(chunk.len() as u64, Ordering::SeqCst);
        let rate = faults.rate(direction);
        if rate > 0 {
            std::thread::sleep(Duration::from_secs_f64(chunk.len() as f64 / rate as f64));
        }
    }
    let _ = to.shutdown(Shutdown::Both);
}

/// One direction: `from`'s bytes to `to`.
fn pipe(from: TcpStream, to: TcpStream, faults: &Arc<Faults>, direction: Direction, seed: u64) {
    let (tx, rx) = sync_channel(QUEUE);
    let f = Arc::clone(faults);
    std::thread::spawn(move || read_side(from, tx, f, seed));
    let f = Arc::clone(faults);
    std::thread::spawn(move || write_side(to, rx, f, direction));
}

impl Relay {
    /// Relays connections on a free port to `target`, client → server at most
    /// `bytes_per_s` (0: unlimited).
    pub fn start(target: SocketAddr, bytes_per_s: u64) -> Relay {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
        let port = listener.local_addr().expect("addr").port();
        let faults = Arc::new(Faults::default());
        faults.rate_up.store(bytes_per_s, Ordering::SeqCst);
        let f = Arc::clone(&faults);
        std::thread::spawn(move || {
            let mut seed = 0x9e37_79b9_7f4a_7c15u64;
            for client in listener.incoming() {
                if f.stopped.load(Ordering::SeqCst) {
                    break;
                }
                let Ok(client) = client else { continue };
                if f.refusing.load(Ordering::SeqCst) {
                    let _ = client.shutdown(Shutdown::Both);
                    continue;
                }
                let Ok(server) = TcpStream::connect(target) else {
                    let _ = client.shutdown(Shutdown::Both);
                    continue;
                };
                let _ = (client.set_nodelay(true), server.set_nodelay(true));
                let clones = (client.try_clone(), server.try_clone());
                let (Ok(c2), Ok(s2)) = clones else { continue };
                if let (Ok(mut live), Ok(c3), Ok(s3)) =
                    (f.live.lock(), client.try_clone(), server.try_clone())
                {
                    live.push(c3);
                    live.push(s3);
                }
                f.connections.fetch_add(1, Ordering::SeqCst);
                seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                pipe(client, server, &f, Direction::Up, seed);
                pipe(s2, c2, &f, Direction::Down, seed.rotate_left(17));
            }
        });
        Relay { port, faults }
    }

    /// The relay's port on 127.0.0.1.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// The relay's address.
    pub fn addr(&self) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], self.port))
    }

    /// Changes the client → server limit (0: unlimited) for bytes from now on.
    pub fn set_rate(&self, bytes_per_s: u64) {
        self.faults.rate_up.store(bytes_per_s, Ordering::SeqCst);
    }

    /// Changes the limit of one direction (0: unlimited).
    pub fn set_rate_of(&self, direction: Direction, bytes_per_s: u64) {
        match direction {
            Direction::Up => self.faults.rate_up.store(bytes_per_s, Ordering::SeqCst),
            Direction::Down => self.faults.rate_down.store(bytes_per_s, Ordering::SeqCst),
        }
    }

    /// Adds `latency` ± `jitter` (uniform) to every chunk from now on, both ways; order is
    /// kept, as TCP keeps it.
    pub fn set_latency(&self, latency: Duration, jitter: Duration) {
        let us = |d: Duration| u64::try_from(d.as_micros()).unwrap_or(u64::MAX);
        self.faults.latency_us.store(us(latency), Ordering::SeqCst);
        self.faults.jitter_us.store(us(jitter.min(latency)), Ordering::SeqCst);
    }

    /// Holds every byte, both ways, for `length` from now (a Wi-Fi dropout): what is sent
    /// meanwhile arrives after it, in order. Returns at once.
    pub fn stall(&self, length: Duration) {
        if let Ok(mut s) = self.faults.stalled_until.lock() {
            let end = Instant::now() + length;
            *s = Some(s.map_or(end, |old| old.max(end)));
        }
    }

    /// Cuts every open connection (both sockets shut down); new ones are relayed.
    pub fn cut(&self) {
        if let Ok(mut live) = self.faults.live.lock() {
            for s in live.drain(..) {
                let _ = s.shutdown(Shutdown::Both);
            }
        }
    }

    /// Closes new connections at once (`true`) or relays them again (`false`).
    pub fn refuse(&self, refusing: bool) {
        self.faults.refusing.store(refusing, Ordering::SeqCst);
    }

    /// Bytes delivered so far in `direction`.
    pub fn delivered(&self, direction: Direction) -> u64 {
        match direction {
            Direction::Up => self.faults.delivered_up.load(Ordering::SeqCst),
            Direction::Down => self.faults.delivered_down.load(Ordering::SeqCst),
        }
    }

    /// Connections relayed so far.
    pub fn connections(&self) -> u64 {
        self.faults.connections.load(Ordering::SeqCst)
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.faults.stopped.store(true, Ordering::SeqCst);
        self.cut();
        // Wake the accept loop.
        let _ = TcpStream::connect(("127.0.0.1", self.port));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An echo server; its address.
    fn echo() -> SocketAddr {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
        let addr = listener.local_addr().expect("addr");
        std::thread::spawn(move || {
            for s in listener.incoming().flatten() {
                std::thread::spawn(move || {
                    let mut s = s;
                    let mut buf = [0u8; 4096];
                    while let Ok(n) = s.read(&mut buf) {
                        if n == 0 || s.write_all(&buf[..n]).is_err() {
                            break;
                        }
                    }
                });
            }
        });
        addr
    }

    fn round_trip(s: &mut TcpStream, byte: u8) -> Duration {
        let t = Instant::now();
        s.write_all(&[byte]).expect("write");
        let mut got = [0u8; 1];
        s.read_exact(&mut got).expect("read");
        assert_eq!(got[0], byte, "in order, unchanged");
        t.elapsed()
    }

    #[test]
    fn latency_stalls_and_cuts_do_what_they_say() {
        let relay = Relay::start(echo(), 0);
        let mut s = TcpStream::connect(relay.addr()).expect("connect");
        s.set_nodelay(true).expect("nodelay");
        assert!(round_trip(&mut s, 1) < Duration::from_millis(50));
        // 40 ms each way.
        relay.set_latency(Duration::from_millis(40), Duration::from_millis(10));
        let rtt = round_trip(&mut s, 2);
        assert!(rtt >= Duration::from_millis(60) && rtt < Duration::from_millis(400), "{rtt:?}");
        relay.set_latency(Duration::ZERO, Duration::ZERO);
        // A stall of 300 ms: the byte waits, then arrives.
        relay.stall(Duration::from_millis(300));
        let rtt = round_trip(&mut s, 3);
        assert!(rtt >= Duration::from_millis(280), "{rtt:?}");
        assert!(round_trip(&mut s, 4) < Duration::from_millis(50), "over after it");
        // A cut: the connection ends; a new one is relayed, unless refused.
        relay.cut();
        let mut buf = [0u8; 1];
        s.set_read_timeout(Some(Duration::from_secs(2))).expect("timeout");
        assert!(matches!(s.read(&mut buf), Ok(0) | Err(_)), "cut");
        let mut again = TcpStream::connect(relay.addr()).expect("connect");
        assert!(round_trip(&mut again, 5) < Duration::from_millis(50));
        relay.refuse(true);
        let mut refused = TcpStream::connect(relay.addr()).expect("connect");
        refused.set_read_timeout(Some(Duration::from_secs(2))).expect("timeout");
        let _ = refused.write_all(&[6]);
        assert!(matches!(refused.read(&mut buf), Ok(0) | Err(_)), "refused");
        assert_eq!(relay.connections(), 2);
    }

    #[test]
    fn a_capped_direction_goes_at_its_rate() {
        let relay = Relay::start(echo(), 0);
        relay.set_rate_of(Direction::Down, 200_000);
        let mut s = TcpStream::connect(relay.addr()).expect("connect");
        let data = vec![7u8; 100_000];
        let t = Instant::now();
        let mut w = s.try_clone().expect("clone");
        let writer = std::thread::spawn(move || w.write_all(&data).expect("write"));
        let mut got = vec![0u8; 100_000];
        s.read_exact(&mut got).expect("read");
        writer.join().expect("writer");
        let took = t.elapsed();
        // 100 kB at 200 kB/s: half a second, give or take a chunk.
        assert!(took >= Duration::from_millis(400) && took < Duration::from_secs(3), "{took:?}");
        // The writer counts a chunk once its write returns, a moment after the reader here
        // has the bytes.
        let deadline = Instant::now() + Duration::from_secs(2);
        while relay.delivered(Direction::Down) < 100_000 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(relay.delivered(Direction::Down), 100_000);
    }
}
