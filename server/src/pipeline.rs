//! The head of the pipeline: consumes what intake accepted, in order per transport, counts
//! it and hands it to the recorder (episode state machine, pre-roll, MCAP writer thread).

use std::time::Duration;

use tokio::sync::mpsc;

use crate::ingest::Ingested;
use crate::metrics::{MessageLabels, Metrics};
use crate::recorder::Recorder;

/// Drains the pipeline channel until every sender is gone, so a graceful stop delivers
/// everything that intake accepted; ticks the recorder's silence checks every 250 ms.
pub(crate) async fn run(
    mut rx: mpsc::Receiver<Ingested>,
    metrics: std::sync::Arc<Metrics>,
    mut recorder: Recorder,
) {
    let mut tick = tokio::time::interval(Duration::from_millis(250));
    loop {
        tokio::select! {
            item = rx.recv() => {
                let Some(item) = item else { break };
                let labels = MessageLabels {
                    rig: item.rig.to_string(),
                    kind: item.message.message_type().name().to_owned(),
                    transport: item.transport,
                };
                metrics.delivered.get_or_create(&labels).inc();
                recorder.on_message(&item).await;
            }
            // Behind on a backlog is not silence: check only with the queue drained.
            _ = tick.tick(), if rx.is_empty() => recorder.tick(crate::ingest::host_now_ns()).await,
        }
    }
}
