//! What a seed decides: a session is a pure function of its seed and the host clock's
//! reading at its start. Two sessions of one seed started at different host times differ
//! in exactly that: every host-clock time (delivery, frames' `host_ns`, `CameraInfo`, the
//! clock exchanges' T2 and T3, the truth's `host_ns`) by the difference of the starts,
//! and nothing else, byte for byte. (`vrgps simulate` starts at the wall clock, so its
//! runs differ by that offset, and in real time also by the real network's timing.)

use vrgps_protocol::Message;
use vrgps_sim::session::{Session, SimConfig};

fn shifted(message: &Message, by_ns: i64) -> Message {
    let mut m = message.clone();
    match &mut m {
        Message::RgbdFrame(f) => f.host_ns += by_ns,
        Message::CameraInfo(c) => c.host_ns += by_ns,
        Message::ClockPong(p) => {
            p.t2_host_ns += by_ns;
            p.t3_host_ns += by_ns;
        }
        _ => {}
    }
    m
}

#[test]
fn one_seed_at_two_start_times_differs_only_by_the_start() {
    let config = SimConfig { width: 64, height: 48, takes: 1, ..SimConfig::default() };
    let (t0, delta) = (1_800_000_000_000_000_000i64, 123_456_789_012i64);
    let (a, truth_a) = Session::new(config.clone(), t0).received_messages();
    let (b, truth_b) = Session::new(config, t0 + delta).received_messages();
    assert_eq!(a.len(), b.len());
    assert!(a.len() > 1000, "{} messages", a.len());
    for (k, ((ta, ma), (tb, mb))) in a.iter().zip(&b).enumerate() {
        assert_eq!(ta + delta, *tb, "message {k}'s delivery");
        assert_eq!(shifted(ma, delta), *mb, "message {k}");
    }
    assert_eq!(truth_a.len(), truth_b.len());
    for (x, y) in truth_a.iter().zip(&truth_b) {
        assert_eq!(x.host_ns + delta, y.host_ns);
        assert_eq!(
            (x.frame_number, x.t_s.to_bits(), x.q1, x.p),
            (y.frame_number, y.t_s.to_bits(), y.q1, y.p)
        );
    }
}
