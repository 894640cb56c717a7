//! Messages from the server to a rig's headset (acknowledgements, recording state, errors),
//! by rig: every open WebSocket of the rig receives them.

use std::collections::HashMap;
use std::sync::Mutex;

use tokio::sync::broadcast;
use vrgps_protocol::Message;

/// Headset-bound messages per rig.
#[derive(Default)]
pub struct HeadsetOutbox {
    rigs: Mutex<HashMap<String, broadcast::Sender<Message>>>,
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

    /// Sends to every open WebSocket of `rig` (none open: dropped, the headset asks again
    /// through the pose's recording flag and its retries).
    pub fn send(&self, rig: &str, message: Message) {
        let _ = self.sender(rig).send(message);
    }
}
