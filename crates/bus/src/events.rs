//! The loop every service runs, once: its inputs (the subscriptions it
//! reads, as one typed event), its heartbeat tick, an event of its own (a
//! learner finishing, a batch's deadline) and shutdown, handed to the
//! service's [`Service`] methods. A service's `run` opens its [`Node`],
//! agrees, subscribes and announces, then calls [`run`]; what is left in
//! the service is what it does with each event.
//!
//! Inputs that have arrived together are handed over together
//! ([`Service::on_inputs`] gets every one that is ready, in arrival order
//! per source): a sim publishes its envs' observations at once, and one
//! batched inference or step over all of them costs much less than one
//! per input.
//!
//! [`Node`]: crate::Node

use futures_util::stream::{SelectAll, StreamExt};
use futures_util::FutureExt;
use std::future::Future;
use std::pin::Pin;

/// Whether a service's loop goes on after an event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Go,
    Stop,
}

/// A service's logic between events. The loop around it is [`run`].
pub trait Service {
    /// What arrives: one variant per subscription (or channel) it reads.
    type Input: Send + 'static;
    /// What its handlers fail with; an error ends the loop and is returned.
    type Error;

    /// Every input that has arrived since the last call (at least one).
    fn on_inputs(
        &mut self,
        inputs: Vec<Self::Input>,
    ) -> impl Future<Output = Result<Flow, Self::Error>>;

    /// The status heartbeat, every period of [`run`]'s tick.
    fn on_heartbeat(&mut self) -> impl Future<Output = Result<Flow, Self::Error>>;

    /// An event of the service's own making, as an input: the learner
    /// finishing an update, a batch's deadline, a re-send timer. It is
    /// polled beside the inputs and dropped when another event comes
    /// first, so it must be cancel-safe. Never, by default.
    fn own_event(&mut self) -> impl Future<Output = Self::Input> {
        std::future::pending()
    }
}

type InputStream<I> = Pin<Box<dyn futures_util::stream::Stream<Item = I> + Send>>;

/// A service's inputs as one stream of its typed events: each source (a
/// subscriber's queue, a channel) with the variant it arrives as.
pub struct Inputs<I> {
    sources: SelectAll<InputStream<I>>,
}

impl<I: Send + 'static> Default for Inputs<I> {
    fn default() -> Self {
        Inputs {
            sources: SelectAll::new(),
        }
    }
}

impl<I: Send + 'static> Inputs<I> {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds `rx`, each item arriving as `as_input(item)`. A closed source
    /// just stops giving inputs; the loop ends when every source has.
    pub fn with<T: Send + 'static>(
        mut self,
        rx: flume::Receiver<T>,
        as_input: impl Fn(T) -> I + Send + 'static,
    ) -> Self {
        self.sources.push(Box::pin(rx.into_stream().map(as_input)));
        self
    }

    /// The next input, or None once every source has closed.
    async fn next(&mut self) -> Option<I> {
        if self.sources.is_empty() {
            return std::future::pending().await;
        }
        self.sources.next().await
    }

    /// Every input ready now, without waiting.
    fn ready(&mut self, into: &mut Vec<I>) {
        while let Some(Some(i)) = self.sources.next().now_or_never() {
            into.push(i);
        }
    }
}

/// What ended a service's loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ended {
    /// `shutdown` resolved.
    Shutdown,
    /// A handler said [`Flow::Stop`].
    Stopped,
    /// Every input source closed (the session went away).
    InputsClosed,
}

/// Runs `service` until `shutdown` resolves, a handler says
/// [`Flow::Stop`] or fails, or every input closes: inputs (with every other
/// input ready at that moment) to [`Service::on_inputs`], its own event
/// likewise, the `heartbeat` tick to [`Service::on_heartbeat`].
pub async fn run<S: Service>(
    service: &mut S,
    mut inputs: Inputs<S::Input>,
    mut heartbeat: tokio::time::Interval,
    shutdown: impl Future<Output = ()>,
) -> Result<Ended, S::Error> {
    enum Next<I> {
        Shutdown,
        Inputs(Vec<I>),
        Closed,
        Tick,
    }
    tokio::pin!(shutdown);
    loop {
        let next = tokio::select! {
            _ = &mut shutdown => Next::Shutdown,
            i = inputs.next() => match i {
                Some(i) => Next::Inputs(vec![i]),
                None => Next::Closed,
            },
            i = service.own_event() => Next::Inputs(vec![i]),
            _ = heartbeat.tick() => Next::Tick,
        };
        let flow = match next {
            Next::Shutdown => return Ok(Ended::Shutdown),
            Next::Closed => return Ok(Ended::InputsClosed),
            Next::Inputs(mut batch) => {
                inputs.ready(&mut batch);
                service.on_inputs(batch).await?
            }
            Next::Tick => service.on_heartbeat().await?,
        };
        if flow == Flow::Stop {
            return Ok(Ended::Stopped);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[derive(Debug, PartialEq)]
    enum In {
        A(u32),
        B(&'static str),
        Due,
    }

    /// Records what it is handed; stops on `B("stop")`; its own event
    /// fires once.
    #[derive(Default)]
    struct Recorder {
        batches: Vec<Vec<In>>,
        beats: u32,
        due: Option<flume::Receiver<()>>,
    }

    impl Service for Recorder {
        type Input = In;
        type Error = String;

        async fn on_inputs(&mut self, inputs: Vec<In>) -> Result<Flow, String> {
            if inputs.contains(&In::B("fail")) {
                return Err("failed".into());
            }
            let stop = inputs.contains(&In::B("stop"));
            self.batches.push(inputs);
            Ok(if stop { Flow::Stop } else { Flow::Go })
        }

        async fn on_heartbeat(&mut self) -> Result<Flow, String> {
            self.beats += 1;
            Ok(Flow::Go)
        }

        fn own_event(&mut self) -> impl Future<Output = In> {
            let due = self.due.clone();
            async move {
                match due {
                    Some(rx) if rx.recv_async().await.is_ok() => In::Due,
                    _ => std::future::pending().await,
                }
            }
        }
    }

    fn quiet_heartbeat() -> tokio::time::Interval {
        // The first tick of an interval is at once: one beat, then none.
        tokio::time::interval(Duration::from_secs(3600))
    }

    #[tokio::test]
    async fn inputs_that_arrived_together_come_as_one_batch_in_order_per_source() {
        let (a_tx, a_rx) = flume::unbounded();
        let (b_tx, b_rx) = flume::unbounded();
        for i in 0..3 {
            a_tx.send(i).unwrap();
        }
        b_tx.send("x").unwrap();
        b_tx.send("stop").unwrap();
        let inputs = Inputs::new().with(a_rx, In::A).with(b_rx, In::B);
        let mut r = Recorder::default();
        let ended = run(&mut r, inputs, quiet_heartbeat(), std::future::pending())
            .await
            .unwrap();
        assert_eq!(ended, Ended::Stopped);
        assert_eq!(r.batches.len(), 1, "{:?}", r.batches);
        let batch = &r.batches[0];
        assert_eq!(batch.len(), 5);
        let a: Vec<_> = batch.iter().filter(|i| matches!(i, In::A(_))).collect();
        assert_eq!(a, [&In::A(0), &In::A(1), &In::A(2)]);
        let b: Vec<_> = batch.iter().filter(|i| matches!(i, In::B(_))).collect();
        assert_eq!(b, [&In::B("x"), &In::B("stop")]);
    }

    #[tokio::test]
    async fn the_loop_ends_on_shutdown_on_closed_inputs_and_on_an_error() {
        let (tx, rx) = flume::unbounded::<u32>();
        let mut r = Recorder::default();
        let ended = run(
            &mut r,
            Inputs::new().with(rx.clone(), In::A),
            quiet_heartbeat(),
            async {},
        )
        .await
        .unwrap();
        assert_eq!(ended, Ended::Shutdown);
        drop(tx);
        let ended = run(
            &mut r,
            Inputs::new().with(rx, In::A),
            quiet_heartbeat(),
            std::future::pending(),
        )
        .await
        .unwrap();
        assert_eq!(ended, Ended::InputsClosed);
        let (tx, rx) = flume::unbounded();
        tx.send("fail").unwrap();
        let err = run(
            &mut r,
            Inputs::new().with(rx, In::B),
            quiet_heartbeat(),
            std::future::pending(),
        )
        .await
        .unwrap_err();
        assert_eq!(err, "failed");
    }

    #[tokio::test]
    async fn the_services_own_event_and_the_heartbeat_reach_it() {
        let (due_tx, due_rx) = flume::unbounded();
        let (b_tx, b_rx) = flume::unbounded();
        let mut r = Recorder {
            due: Some(due_rx),
            ..Default::default()
        };
        due_tx.send(()).unwrap();
        let stop_later = async move {
            tokio::time::sleep(Duration::from_millis(50)).await;
            b_tx.send("stop").unwrap();
        };
        let inputs = Inputs::new().with(b_rx, In::B);
        let (ended, _) = tokio::join!(
            run(&mut r, inputs, quiet_heartbeat(), std::future::pending()),
            stop_later
        );
        assert_eq!(ended.unwrap(), Ended::Stopped);
        assert!(r.batches.contains(&vec![In::Due]), "{:?}", r.batches);
        assert_eq!(r.batches.last().unwrap(), &vec![In::B("stop")]);
        assert_eq!(r.beats, 1);
    }
}
