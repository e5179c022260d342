//! Closes connections that carry no bytes for a while.
//!
//! tonic (through hyper) has no idle or header-read timeout for HTTP/2: a client can open TCP
//! connections, send nothing (not even the HTTP/2 preface or a TLS hello) and hold them forever.
//! [`IdleTimeout`] wraps each accepted stream and fails its next read with `TimedOut` once no
//! byte went either way for the configured time; the transport then drops the connection. With
//! HTTP/2 keepalive pings set shorter than the idle time, a healthy connection waiting on a long
//! request stays busy with pings and is never cut.
//!
//! It also closes connections gracefully ("lingering close"): when the transport drops a
//! connection (after its last response, or at the end of a drain), the socket is shut down for
//! writing and read until the client closes it (at most [`LINGER`]) instead of being closed with
//! unread bytes — which makes the kernel answer with a reset that can destroy a response the
//! client has not read yet (seen with multi-megabyte crowns during a SIGTERM drain).
//! [`wait_lingering`] lets the server wait for those closes before the process exits.

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tokio::time::{Instant, Sleep};
use tonic::transport::server::Connected;

/// Longest wait for a client to close a connection the server has finished with.
pub const LINGER: Duration = Duration::from_secs(2);

/// Connections being closed gracefully right now (all servers of the process).
static LINGERING: AtomicUsize = AtomicUsize::new(0);

/// A TCP stream that errors once idle for `limit` and closes gracefully (see the module docs).
pub struct IdleTimeout {
    /// `Some` until dropped (then handed to the lingering close).
    inner: Option<TcpStream>,
    limit: Duration,
    timer: Pin<Box<Sleep>>,
}

impl IdleTimeout {
    /// Wraps `inner`; the clock starts now.
    pub fn new(inner: TcpStream, limit: Duration) -> IdleTimeout {
        IdleTimeout {
            inner: Some(inner),
            limit,
            timer: Box::pin(tokio::time::sleep(limit)),
        }
    }

    fn io(&mut self) -> &mut TcpStream {
        self.inner
            .as_mut()
            .expect("the stream is present until the wrapper is dropped")
    }

    fn touch(&mut self) {
        let next = Instant::now() + self.limit;
        self.timer.as_mut().reset(next);
    }
}

impl Connected for IdleTimeout {
    type ConnectInfo = <TcpStream as Connected>::ConnectInfo;
    fn connect_info(&self) -> Self::ConnectInfo {
        self.inner
            .as_ref()
            .expect("the stream is present until the wrapper is dropped")
            .connect_info()
    }
}

impl AsyncRead for IdleTimeout {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        match Pin::new(self.io()).poll_read(cx, buf) {
            Poll::Ready(r) => {
                if buf.filled().len() > before {
                    self.touch();
                }
                Poll::Ready(r)
            }
            Poll::Pending => match self.timer.as_mut().poll(cx) {
                Poll::Ready(()) => Poll::Ready(Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    "connection idle for longer than idle_timeout_s",
                ))),
                Poll::Pending => Poll::Pending,
            },
        }
    }
}

impl AsyncWrite for IdleTimeout {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        let r = Pin::new(self.io()).poll_write(cx, buf);
        if matches!(r, Poll::Ready(Ok(n)) if n > 0) {
            self.touch();
        }
        r
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(self.io()).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(self.io()).poll_shutdown(cx)
    }
    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let r = Pin::new(self.io()).poll_write_vectored(cx, bufs);
        if matches!(r, Poll::Ready(Ok(n)) if n > 0) {
            self.touch();
        }
        r
    }
    fn is_write_vectored(&self) -> bool {
        self.inner.as_ref().is_some_and(|s| s.is_write_vectored())
    }
}

impl Drop for IdleTimeout {
    fn drop(&mut self) {
        let Some(stream) = self.inner.take() else {
            return;
        };
        // Outside a runtime (process teardown) the socket just closes.
        let Ok(handle) = tokio::runtime::Handle::try_current() else {
            return;
        };
        LINGERING.fetch_add(1, Ordering::AcqRel);
        handle.spawn(async move {
            linger(stream).await;
            LINGERING.fetch_sub(1, Ordering::AcqRel);
        });
    }
}

/// Shuts the write side (the client reads everything sent, then end of stream) and reads until
/// the client closes, at most [`LINGER`].
async fn linger(mut s: TcpStream) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let _ = s.shutdown().await;
    let mut buf = [0u8; 4096];
    let _ = tokio::time::timeout(LINGER, async {
        while let Ok(n) = s.read(&mut buf).await {
            if n == 0 {
                break;
            }
        }
    })
    .await;
}

/// Waits until no connection of this process is still closing, at most `max`.
pub async fn wait_lingering(max: Duration) {
    let end = Instant::now() + max;
    while LINGERING.load(Ordering::Acquire) > 0 && Instant::now() < end {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The accepted connections of `listener`, each wrapped in [`IdleTimeout`]; accept errors are
/// logged and skipped (a full fd table must not end the server).
pub fn incoming(
    listener: tokio::net::TcpListener,
    limit: Duration,
) -> impl tokio_stream::Stream<Item = io::Result<IdleTimeout>> {
    use tokio_stream::StreamExt;
    tokio_stream::wrappers::TcpListenerStream::new(listener).filter_map(move |r| match r {
        Ok(s) => {
            let _ = s.set_nodelay(true);
            Some(Ok(IdleTimeout::new(s, limit)))
        }
        Err(e) => {
            tracing::warn!(error = %e, "accept failed");
            None
        }
    })
}
