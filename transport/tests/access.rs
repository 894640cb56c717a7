//! Zenoh's own access control is the judge: real zenoh sessions over mutual TLS on
//! loopback, with the lab's credentials from `vrgps-credentials`. A server session that
//! enforces [`AccessControl`] hears rig-1's certificate on rig-1's keys only, hears nothing
//! that rig-2's certificate puts on rig-1's keys, and no session without a certificate
//! signed by the lab's CA reaches it at all.

use std::sync::{Arc, Mutex};

use std::time::Duration;
use zenoh::Wait;

use vrgps_credentials::{Lab, Role, rig_common_name};
use vrgps_transport::{
    AccessControl, RigIdentity, ZenohMode, ZenohSettings, ZenohTls, open, open_with_access,
};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port()
}

fn settings(listen: Vec<String>, connect: Vec<String>, tls: Option<ZenohTls>) -> ZenohSettings {
    ZenohSettings {
        mode: ZenohMode::Peer,
        listen,
        connect,
        multicast_scouting: false,
        allow_remote: false,
        tls,
    }
}

fn tls(lab: &Lab, issued: &vrgps_credentials::Issued) -> ZenohTls {
    ZenohTls {
        ca: lab.ca_certificate(),
        certificate: issued.certificate.clone(),
        key: issued.key.clone(),
        trusted_servers: Vec::new(),
    }
}

/// Waits until `session` has a peer, or `wait` passes.
async fn connected(session: &zenoh::Session, wait: Duration) -> bool {
    let deadline = std::time::Instant::now() + wait;
    while std::time::Instant::now() < deadline {
        if session.info().peers_zid().await.next().is_some() {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    false
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rigs_certificate_puts_only_on_its_own_keys() {
    let dir = tempfile::tempdir().expect("tempdir");
    let lab = Lab::open(&dir.path().join("lab")).expect("lab");
    let server_cert = lab
        .issue(&Role::Server { name: "rig-server".into(), hosts: vec!["127.0.0.1".into()] })
        .expect("server");
    let rig1 = lab.issue(&Role::Rig { rig: "rig-1".into(), generation: 1 }).expect("rig-1");
    let rig2 = lab.issue(&Role::Rig { rig: "rig-2".into(), generation: 1 }).expect("rig-2");
    let endpoint = format!("tls/127.0.0.1:{}", free_port());

    let access = AccessControl::new(
        vec![
            RigIdentity { rig: "rig-1".into(), common_name: rig_common_name("rig-1", 1) },
            RigIdentity { rig: "rig-2".into(), common_name: rig_common_name("rig-2", 1) },
        ],
        Vec::new(),
    );
    let server = open_with_access(
        &settings(vec![endpoint.clone()], Vec::new(), Some(tls(&lab, &server_cert))),
        &access,
    )
    .await
    .expect("server session");
    let heard: Arc<Mutex<Vec<String>>> = Arc::default();
    let sink = heard.clone();
    let _subscriber = server
        .declare_subscriber("vrgps/rig/*/headset/*")
        .callback(move |s| sink.lock().expect("lock").push(s.key_expr().to_string()))
        .await
        .expect("subscriber");
    let _queryable = server
        .declare_queryable("vrgps/rig/*/clock")
        .callback(|q| {
            let key = q.key_expr().clone();
            let _ = q.reply(key, "pong").wait();
        })
        .await
        .expect("queryable");

    let client = |issued: &vrgps_credentials::Issued| {
        settings(Vec::new(), vec![endpoint.clone()], Some(tls(&lab, issued)))
    };
    let one = open(&client(&rig1)).await.expect("rig-1 session");
    let two = open(&client(&rig2)).await.expect("rig-2 session");
    assert!(connected(&one, Duration::from_secs(10)).await, "rig-1 did not connect");
    assert!(connected(&two, Duration::from_secs(10)).await, "rig-2 did not connect");
    // Declarations travel before data: give the subscriber's a moment to reach both.
    tokio::time::sleep(Duration::from_millis(500)).await;

    for _ in 0..5 {
        one.put("vrgps/rig/rig-1/headset/status", "one").await.expect("put");
        two.put("vrgps/rig/rig-1/headset/status", "forged").await.expect("put");
        two.put("vrgps/rig/rig-2/headset/status", "two").await.expect("put");
        one.put("vrgps/rig/rig-2/headset/hands", "forged").await.expect("put");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let heard_keys = heard.lock().expect("lock").clone();
    let count = |k: &str| heard_keys.iter().filter(|h| h.as_str() == k).count();
    assert_eq!(count("vrgps/rig/rig-1/headset/status"), 5, "{heard_keys:?}");
    assert_eq!(count("vrgps/rig/rig-2/headset/status"), 5, "{heard_keys:?}");
    assert_eq!(count("vrgps/rig/rig-2/headset/hands"), 0, "{heard_keys:?}");
    assert_eq!(heard_keys.len(), 10, "forged puts arrived: {heard_keys:?}");

    // Clock sync: a rig's own clock answers, another rig's does not.
    let replies = |s: &zenoh::Session, key: &'static str| {
        let s = s.clone();
        async move {
            let r = s.get(key).timeout(Duration::from_secs(2)).await.expect("get");
            let mut n = 0;
            while let Ok(reply) = r.recv_async().await {
                n += usize::from(reply.result().is_ok());
            }
            n
        }
    };
    assert_eq!(replies(&one, "vrgps/rig/rig-1/clock").await, 1);
    assert_eq!(replies(&one, "vrgps/rig/rig-2/clock").await, 0);

    // No certificate: TLS that trusts the lab's CA but shows none (the server asks for
    // one), and plain TCP to the TLS port. Neither link opens.
    let mut bare = client(&rig1).to_zenoh_config().expect("config");
    for key in ["connect_certificate", "connect_private_key"] {
        bare.insert_json5(&format!("transport/link/tls/{key}"), "null").expect("unset");
    }
    let bare = zenoh::open(bare).await.expect("bare session");
    assert!(
        !connected(&bare, Duration::from_secs(3)).await,
        "a session without a certificate connected"
    );
    bare.put("vrgps/rig/rig-1/headset/status", "bare").await.expect("put");
    let plain_endpoint = endpoint.replace("tls/", "tcp/");
    let plain =
        open(&settings(Vec::new(), vec![plain_endpoint], None)).await.expect("plain session");
    assert!(
        !connected(&plain, Duration::from_secs(3)).await,
        "plain TCP connected to the TLS port"
    );
    // A certificate from another lab's CA: the handshake fails, no peer.
    let other = Lab::open(&dir.path().join("other-lab")).expect("other lab");
    let stranger =
        other.issue(&Role::Rig { rig: "rig-1".into(), generation: 1 }).expect("stranger");
    let mut stranger_tls = tls(&other, &stranger);
    stranger_tls.ca = lab.ca_certificate();
    let outsider = open(&settings(Vec::new(), vec![endpoint.clone()], Some(stranger_tls)))
        .await
        .expect("outsider session");
    assert!(
        !connected(&outsider, Duration::from_secs(3)).await,
        "another lab's certificate connected"
    );
    outsider.put("vrgps/rig/rig-1/headset/status", "outsider").await.expect("put");
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(heard.lock().expect("lock").len(), 10);
}
