//! Subscriptions that hand each decoded message to a callback, for state that keeps the latest
//! value (progress marks, counters of a status line) rather than queueing every input like an
//! [`crate::Inbox`]. Decoding is the inbox's: every sample is counted as received in the
//! owner's [`NodeStats`], every payload that does not decode as a decode error, with a
//! rate-limited warning naming the topic; none reaches the callback.

use std::sync::Arc;

use egovox_proto::Named;

use crate::{Bus, BusError, Event, NodeContext, NodeStats, zerr};

/// A live [`Bus::watch`] subscription; dropping it unsubscribes.
pub struct Watch {
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl Bus {
    /// Subscribes to `{ns}/{pattern}` (zenoh wildcards allowed), decoding each sample as `M` and
    /// calling `on_message(topic, message)` with the topic suffix; counts go to `stats`.
    pub async fn watch<M: Named>(
        &self,
        pattern: &str,
        stats: Arc<NodeStats>,
        on_message: impl Fn(&str, M) + Send + Sync + 'static,
    ) -> Result<Watch, BusError> {
        let key = self.key(pattern);
        let bus = self.clone();
        let subscriber = self
            .session()
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let topic = bus.suffix(sample.key_expr().as_str());
                let payload = sample.payload().to_bytes();
                stats.count(topic, Event::Received, payload.len());
                match M::decode(payload.as_ref()) {
                    Ok(m) => on_message(topic, m),
                    Err(error) => stats.decode_failed(
                        topic,
                        payload.len(),
                        &format!("{}: {error}", M::FULL_NAME),
                    ),
                }
            })
            .await
            .map_err(zerr(format!("declare subscriber {key}")))?;
        Ok(Watch {
            _subscriber: subscriber,
        })
    }
}

impl NodeContext {
    /// [`Bus::watch`] with this node's statistics.
    pub async fn watch<M: Named>(
        &self,
        pattern: &str,
        on_message: impl Fn(&str, M) + Send + Sync + 'static,
    ) -> Result<Watch, BusError> {
        self.bus()
            .watch(pattern, self.stats().clone(), on_message)
            .await
    }
}
