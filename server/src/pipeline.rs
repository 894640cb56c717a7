//! The head of the pipeline: consumes what intake accepted, in order per transport.
//!
//! Today it counts deliveries; the recorder (episode state machine and MCAP writer) takes
//! its messages from here.

use tokio::sync::mpsc;

use crate::ingest::Ingested;
use crate::metrics::{MessageLabels, Metrics};

/// Drains the pipeline channel until every sender is gone, so a graceful stop delivers
/// everything that intake accepted.
pub(crate) async fn run(mut rx: mpsc::Receiver<Ingested>, metrics: std::sync::Arc<Metrics>) {
    while let Some(item) = rx.recv().await {
        let labels = MessageLabels {
            rig: item.rig.to_string(),
            kind: item.message.message_type().name().to_owned(),
            transport: item.transport,
        };
        metrics.delivered.get_or_create(&labels).inc();
    }
}
