//! Real servers for tests, each started by the test that needs it and stopped when the
//! test's handle drops: no mock stands in for an engine the tests can run.
//!
//! - [`Postgres`]: a throwaway cluster of the machine's PostgreSQL (Debian's
//!   `postgresql-15`: `initdb` once per test process into a template, then per server a
//!   copy of it on a free loopback port, password authentication on, run as `nobody`
//!   when the tests run as root, since PostgreSQL refuses root).
//! - [`S3Server`]: `s3s-fs`, an S3-compatible server over a folder (crates.io), with its
//!   access key, multipart uploads and ranged reads.
//! - [`Relay`]: a fault-injecting TCP relay (latency with jitter, stalls, cuts, refused
//!   connections, bandwidth caps; no `tc netem` here).

mod postgres_cluster;
mod relay;
mod s3;

pub use postgres_cluster::Postgres;
pub use relay::{Direction, Relay};
pub use s3::{ACCESS_KEY, S3Server, SECRET_KEY};

/// A free TCP port on loopback (bound, then released for the server to take).
pub fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a free port");
    listener.local_addr().expect("local address").port()
}
