//! Messages from the server to a rig's headset (acknowledgements, recording state, errors),
//! by rig: every open WebSocket of the rig receives them, and the zenoh edge publishes
//! each on `vrgps/rig/<rig>/server/<message>` for zenoh-only clients.

use std::collections::HashMap;
use std::sync::Mutex;

use tokio::sync::broadcast;
use vrgps_protocol::Message;

/// Headset-bound messages per rig.
pub struct HeadsetOutbox {
    rigs: Mutex<HashMap<String, broadcast::Sender<Message>>>,
    /// Every rig's messages, for the zenoh edge.
    all: broadcast::Sender<(String, Message)>,
}

impl Default for HeadsetOutbox {
    fn default() -> Self {
        HeadsetOutbox { rigs: Mutex::default(), all: broadcast::channel(256).0 }
    }
}

impl HeadsetOutbox {
    fn sender(&self, rig: &str) -> broadcast::Sender<Message> {
        let mut rigs = self.rigs.lock().unwrap_or_else(|p| p.into_inner());
        rigs.entry(rig.to_owned()).or_insert_with(|| broadcast::channel(64).0).clone()
    }

    /// What a new WebSocket of `rig` will receive from now on.
    pub fn subscribe(&self, rig: &str) -> broadcast::Receiver<Message> {
        self.sender(rig).subscribe()
    }

    /// Every rig's messages from now on, with their rig (the zenoh edge's publisher).
    pub fn subscribe_all(&self) -> broadcast::Receiver<(String, Message)> {
        self.all.subscribe()
    }

    /// Sends to every open WebSocket of `rig` and to the zenoh edge (none listening:
    /// dropped, the headset asks again through the pose's recording flag and its retries).
    pub fn send(&self, rig: &str, message: Message) {
        let _ = self.all.send((rig.to_owned(), message.clone()));
        let _ = self.sender(rig).send(message);
    }
}
