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

/// The hard world's messages are what a real headset may send: every one encodes and
/// decodes to itself (the codec validates: untracked hands, joints valid but not tracked),
/// hands are lost and fingers frozen at times, and its pinches still start and stop a take.
#[test]
fn a_hard_world_session_speaks_the_protocol() {
    use vrgps_sim::session::World;
    let config = SimConfig {
        width: 64,
        height: 48,
        takes: 1,
        world: World::Hard,
        part_class: vrgps_protocol::PartClass::Door,
        ..SimConfig::default()
    };
    // Dropouts often enough that a take surely has some (at the default rate, 0.05 per
    // second and hand, a take may have none).
    let config = SimConfig {
        tracker: vrgps_sim::tracker::TrackerConfig { dropout_per_s: 1.0, ..config.tracker },
        ..config
    };
    let (messages, _) = Session::new(config, 0).received_messages();
    let (mut lost, mut frozen, mut pinches) = (0, 0, 0);
    for (_, message) in &messages {
        let bytes = vrgps_protocol::encode(message).expect("encodes");
        assert_eq!(&vrgps_protocol::decode_slice(&bytes).expect("decodes"), message);
        if let Message::Hands(h) = message {
            for hand in [&h.left, &h.right] {
                lost += usize::from(!hand.tracked);
                frozen += usize::from(
                    hand.tracked
                        && hand
                            .joints
                            .iter()
                            .any(|j| j.flags & vrgps_protocol::joint_flags::POSITION_TRACKED == 0),
                );
            }
            // The other (left) hand's pinch as the runtime reports it.
            pinches += usize::from(h.left.tracked && h.left.pinch_strength >= 0.8);
        }
    }
    assert!(lost > 0 && frozen > 0, "lost {lost}, frozen {frozen}");
    assert!(pinches >= 4, "{pinches} hands packets with the left hand pinching");
}
