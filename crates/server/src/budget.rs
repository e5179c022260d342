//! A byte budget on GenerateCrown request messages, taken *before* they are buffered.
//!
//! tonic reads a whole request message into memory before the handler (and so admission
//! control) sees it, so without a bound 16 clients × a 60 MiB message hold ~1 GB before the
//! first is refused. This layer reads the 5-byte gRPC message prefix (flag + big-endian length)
//! from the first bytes of each GenerateCrown request body and reserves that many bytes from a
//! process-wide budget (`max_buffered_bytes`) before it lets any more of the body through. While
//! the budget is spent the body is not read, so HTTP/2 flow control holds the client back (its
//! deadline still runs: a request that waits too long ends DEADLINE_EXCEEDED, and its waiting
//! reservation is dropped with it). The reservation is released when the request's response is
//! ready — the decoded message lives until then.
//!
//! Reservations are all-or-nothing per message and granted in arrival order (a fair
//! semaphore), so two half-read messages can never deadlock each other. A declared length over
//! the whole budget is passed through unreserved: tonic refuses it as over `max_message_bytes`
//! (which the configuration keeps ≤ the budget) from the same prefix, before buffering it.
//! Other RPCs (health, model info, the batch stream, whose items are bounded by its per-stream
//! concurrency) are not counted.

use std::future::Future;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};

use bytes::Bytes;
use http_body::{Body, Frame, SizeHint};
use tokio::sync::{AcquireError, OwnedSemaphorePermit, Semaphore};

/// The RPC whose messages are counted.
const PATH: &str = "/crownsmith.v1.Crownsmith/GenerateCrown";
/// Budget unit: the semaphore counts KiB (its permits are `u32`).
const UNIT: u64 = 1024;

/// The shared budget (see the module docs).
#[derive(Debug, Clone)]
pub struct BudgetLayer {
    sem: Arc<Semaphore>,
    units: u32,
}

impl BudgetLayer {
    /// A budget of `bytes` (rounded down to KiB, at least 1 KiB; at most ~4 TiB).
    pub fn new(bytes: u64) -> BudgetLayer {
        let units = u32::try_from((bytes / UNIT).max(1)).unwrap_or(u32::MAX >> 3);
        let units = units.min(Semaphore::MAX_PERMITS as u32);
        BudgetLayer {
            sem: Arc::new(Semaphore::new(units as usize)),
            units,
        }
    }

    /// Bytes not reserved right now.
    pub fn available_bytes(&self) -> u64 {
        self.sem.available_permits() as u64 * UNIT
    }
}

impl<S> tower::Layer<S> for BudgetLayer {
    type Service = Budgeted<S>;
    fn layer(&self, inner: S) -> Budgeted<S> {
        Budgeted {
            inner,
            budget: self.clone(),
        }
    }
}

/// The service wrapper of [`BudgetLayer`].
#[derive(Debug, Clone)]
pub struct Budgeted<S> {
    inner: S,
    budget: BudgetLayer,
}

/// Holds the message's reservation; shared by the body (which fills it) and the response
/// future (which keeps it until the response is ready).
type Held = Arc<Mutex<Option<OwnedSemaphorePermit>>>;

impl<S, B> tower::Service<http::Request<tonic::body::Body>> for Budgeted<S>
where
    S: tower::Service<http::Request<tonic::body::Body>, Response = http::Response<B>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<B>;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<tonic::body::Body>) -> Self::Future {
        if req.uri().path() != PATH {
            let fut = self.inner.call(req);
            return Box::pin(fut);
        }
        let held: Held = Arc::new(Mutex::new(None));
        let (parts, body) = req.into_parts();
        let body = tonic::body::Body::new(CountedBody {
            inner: body,
            prefix: Vec::with_capacity(5),
            state: State::Prefix,
            budget: self.budget.clone(),
            held: Arc::clone(&held),
        });
        let fut = self.inner.call(http::Request::from_parts(parts, body));
        Box::pin(async move {
            let r = fut.await;
            // The response is ready: the decoded message is gone; give its bytes back.
            drop(held.lock().unwrap_or_else(|p| p.into_inner()).take());
            r
        })
    }
}

type Acquire = Pin<Box<dyn Future<Output = Result<OwnedSemaphorePermit, AcquireError>> + Send>>;

enum State {
    /// Reading the 5-byte message prefix.
    Prefix,
    /// Waiting for the reservation; the frame read so far is held back until it is granted.
    Waiting(Acquire, Option<Frame<Bytes>>),
    /// Reserved (or not counted): frames pass through.
    Open,
}

/// A request body that reserves its message's size before passing more than its prefix on.
struct CountedBody {
    inner: tonic::body::Body,
    prefix: Vec<u8>,
    state: State,
    budget: BudgetLayer,
    held: Held,
}

impl CountedBody {
    /// After a data frame while reading the prefix: start waiting once the length is known.
    fn after_prefix_bytes(&mut self, frame: Frame<Bytes>) -> Option<Frame<Bytes>> {
        if let Some(data) = frame.data_ref() {
            let need = 5 - self.prefix.len();
            self.prefix.extend_from_slice(&data[..need.min(data.len())]);
        }
        if self.prefix.len() < 5 {
            return Some(frame);
        }
        let len = u64::from(u32::from_be_bytes([
            self.prefix[1],
            self.prefix[2],
            self.prefix[3],
            self.prefix[4],
        ]));
        let units = len.div_ceil(UNIT).max(1);
        match u32::try_from(units) {
            Ok(u) if u <= self.budget.units => {
                let sem = Arc::clone(&self.budget.sem);
                self.state = State::Waiting(Box::pin(sem.acquire_many_owned(u)), Some(frame));
                None
            }
            // Larger than the whole budget: tonic refuses it from the prefix (over the message
            // limit); nothing to reserve.
            _ => {
                self.state = State::Open;
                Some(frame)
            }
        }
    }
}

impl Body for CountedBody {
    type Data = Bytes;
    type Error = tonic::Status;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Self::Error>>> {
        let this = self.get_mut();
        loop {
            match &mut this.state {
                State::Open => return Pin::new(&mut this.inner).poll_frame(cx),
                State::Waiting(acquire, frame) => {
                    let permit = match acquire.as_mut().poll(cx) {
                        Poll::Pending => return Poll::Pending,
                        Poll::Ready(p) => p.ok(),
                    };
                    let frame = frame.take();
                    *this.held.lock().unwrap_or_else(|p| p.into_inner()) = permit;
                    this.state = State::Open;
                    if let Some(f) = frame {
                        return Poll::Ready(Some(Ok(f)));
                    }
                }
                State::Prefix => match Pin::new(&mut this.inner).poll_frame(cx) {
                    Poll::Ready(Some(Ok(frame))) => {
                        if let Some(f) = this.after_prefix_bytes(frame) {
                            return Poll::Ready(Some(Ok(f)));
                        }
                    }
                    other => return other,
                },
            }
        }
    }

    fn is_end_stream(&self) -> bool {
        matches!(self.state, State::Open | State::Prefix) && self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use http_body_util::BodyExt;
    use std::time::Duration;
    use tower::{Layer, Service, ServiceExt};

    /// A gRPC-framed message of `len` payload bytes, sent as `chunks` body frames.
    fn framed(len: usize, chunks: usize) -> tonic::body::Body {
        let mut msg = vec![0u8];
        msg.extend_from_slice(&(len as u32).to_be_bytes());
        msg.extend(std::iter::repeat_n(7u8, len));
        let step = msg.len().div_ceil(chunks);
        let frames: Vec<Result<Frame<Bytes>, tonic::Status>> = msg
            .chunks(step)
            .map(|c| Ok(Frame::data(Bytes::copy_from_slice(c))))
            .collect();
        tonic::body::Body::new(http_body_util::StreamBody::new(tokio_stream::iter(frames)))
    }

    fn request(path: &str, body: tonic::body::Body) -> http::Request<tonic::body::Body> {
        http::Request::builder()
            .uri(format!("http://x{path}"))
            .body(body)
            .expect("request")
    }

    /// Bytes read by the services below and not answered yet: now, and the most at any time.
    #[derive(Default)]
    struct InMemory {
        now: std::sync::atomic::AtomicU64,
        most: std::sync::atomic::AtomicU64,
    }

    type Answer =
        Pin<Box<dyn Future<Output = Result<http::Response<()>, std::convert::Infallible>> + Send>>;

    /// A service that reads the whole body, then holds it for `hold` before answering: the
    /// shape of tonic decoding a unary message and the handler working on it.
    fn reader(
        hold: Duration,
        mem: Arc<InMemory>,
    ) -> impl tower::Service<
        http::Request<tonic::body::Body>,
        Response = http::Response<()>,
        Error = std::convert::Infallible,
        Future = Answer,
    > + Clone {
        use std::sync::atomic::Ordering::SeqCst;
        tower::service_fn(move |req: http::Request<tonic::body::Body>| {
            let mem = Arc::clone(&mem);
            Box::pin(async move {
                let bytes = req.into_body().collect().await.expect("body").to_bytes();
                let n = bytes.len() as u64;
                let now = mem.now.fetch_add(n, SeqCst) + n;
                mem.most.fetch_max(now, SeqCst);
                tokio::time::sleep(hold).await;
                mem.now.fetch_sub(n, SeqCst);
                Ok::<_, std::convert::Infallible>(http::Response::new(()))
            }) as Answer
        })
    }

    /// Three 600 KiB messages against a 1 MiB budget: never two in memory at once, each waits
    /// for the one before it to be answered, all complete (no partial-reservation deadlock),
    /// and the budget is whole again afterwards.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn messages_wait_for_the_budget_and_give_it_back() {
        let layer = BudgetLayer::new(1 << 20);
        let mem = Arc::new(InMemory::default());
        let svc = layer.layer(reader(Duration::from_millis(150), Arc::clone(&mem)));
        let t0 = std::time::Instant::now();
        let calls: Vec<_> = (0..3)
            .map(|_| {
                let mut s = svc.clone();
                tokio::spawn(async move {
                    s.ready()
                        .await
                        .expect("ready")
                        .call(request(PATH, framed(600 << 10, 40)))
                        .await
                        .expect("call");
                    std::time::Instant::now()
                })
            })
            .collect();
        let mut done = Vec::new();
        for c in calls {
            done.push(c.await.expect("join").duration_since(t0));
        }
        done.sort();
        // One at a time: the last finishes ≥ three holds after the start.
        assert!(done[2] >= Duration::from_millis(450), "{done:?}");
        let most = mem.most.load(std::sync::atomic::Ordering::SeqCst);
        assert!(
            most <= (600 << 10) + 5,
            "{most} bytes in memory at once: more than one message"
        );
        assert_eq!(layer.available_bytes(), 1 << 20);
    }

    /// Without the layer the same three messages are in memory together (the test above can
    /// fail).
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn without_the_budget_the_messages_are_in_memory_together() {
        let mem = Arc::new(InMemory::default());
        let svc = reader(Duration::from_millis(150), Arc::clone(&mem));
        let calls: Vec<_> = (0..3)
            .map(|_| {
                let mut s = svc.clone();
                tokio::spawn(async move {
                    s.ready()
                        .await
                        .expect("ready")
                        .call(request(PATH, framed(600 << 10, 40)))
                        .await
                        .expect("call");
                })
            })
            .collect();
        for c in calls {
            c.await.expect("join");
        }
        assert!(mem.most.load(std::sync::atomic::Ordering::SeqCst) > 1 << 20);
    }

    /// Other RPCs are not counted, and a declared length beyond the whole budget is passed on
    /// for tonic to refuse, without waiting.
    #[tokio::test]
    async fn other_paths_and_oversized_prefixes_pass_without_a_reservation() {
        let layer = BudgetLayer::new(64 << 10);
        let mut svc = layer.layer(reader(Duration::ZERO, Arc::new(InMemory::default())));
        tokio::time::timeout(Duration::from_secs(5), async {
            svc.ready()
                .await
                .expect("ready")
                .call(request(
                    "/grpc.health.v1.Health/Check",
                    framed(200 << 10, 4),
                ))
                .await
                .expect("health");
            svc.ready()
                .await
                .expect("ready")
                .call(request(PATH, framed(200 << 10, 4)))
                .await
                .expect("oversized");
        })
        .await
        .expect("no wait");
        assert_eq!(layer.available_bytes(), 64 << 10);
    }
}
