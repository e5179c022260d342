//! Closes connections that carry no bytes for a while.
//!
//! tonic (through hyper) has no idle or header-read timeout for HTTP/2: a client can open TCP
//! connections, send nothing (not even the HTTP/2 preface or a TLS hello) and hold them forever.
//! [`IdleTimeout`] wraps each accepted stream and fails its next read with `TimedOut` once no
//! byte went either way for the configured time; the transport then drops the connection. With
//! HTTP/2 keepalive pings set shorter than the idle time, a healthy connection waiting on a long
//! request stays busy with pings and is never cut.

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tokio::time::{Instant, Sleep};
use tonic::transport::server::Connected;

/// A TCP stream that errors once idle for `limit` (see the module docs).
pub struct IdleTimeout {
    inner: TcpStream,
    limit: Duration,
    timer: Pin<Box<Sleep>>,
}

impl IdleTimeout {
    /// Wraps `inner`; the clock starts now.
    pub fn new(inner: TcpStream, limit: Duration) -> IdleTimeout {
        IdleTimeout {
            inner,
            limit,
            timer: Box::pin(tokio::time::sleep(limit)),
        }
    }

    fn touch(&mut self) {
        let next = Instant::now() + self.limit;
        self.timer.as_mut().reset(next);
    }
}

impl Connected for IdleTimeout {
    type ConnectInfo = <TcpStream as Connected>::ConnectInfo;
    fn connect_info(&self) -> Self::ConnectInfo {
        self.inner.connect_info()
    }
}

impl AsyncRead for IdleTimeout {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        match Pin::new(&mut self.inner).poll_read(cx, buf) {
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
        let r = Pin::new(&mut self.inner).poll_write(cx, buf);
        if matches!(r, Poll::Ready(Ok(n)) if n > 0) {
            self.touch();
        }
        r
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let r = Pin::new(&mut self.inner).poll_write_vectored(cx, bufs);
        if matches!(r, Poll::Ready(Ok(n)) if n > 0) {
            self.touch();
        }
        r
    }
    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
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
