//! Maps tonic's answer to an oversized message (OUT_OF_RANGE, "message length too large") to
//! RESOURCE_EXHAUSTED, the code gRPC's C core uses and the API documents; the message, which
//! names the size and the limit, is kept.

use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};

use http::HeaderValue;

/// The tower layer (see the module docs).
#[derive(Debug, Clone, Copy, Default)]
pub struct OversizeLayer;

impl<S> tower::Layer<S> for OversizeLayer {
    type Service = Oversize<S>;
    fn layer(&self, inner: S) -> Oversize<S> {
        Oversize(inner)
    }
}

/// The service wrapper of [`OversizeLayer`].
#[derive(Debug, Clone)]
pub struct Oversize<S>(S);

fn is_oversize(headers: &http::HeaderMap) -> bool {
    let code_11 = headers
        .get("grpc-status")
        .is_some_and(|v| v.as_bytes() == b"11");
    code_11
        && headers
            .get("grpc-message")
            .and_then(|m| m.to_str().ok())
            .is_some_and(|m| m.replace("%20", " ").contains("message length too large"))
}

impl<S, Req, B> tower::Service<Req> for Oversize<S>
where
    S: tower::Service<Req, Response = http::Response<B>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<B>;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.0.poll_ready(cx)
    }

    fn call(&mut self, req: Req) -> Self::Future {
        let fut = self.0.call(req);
        Box::pin(async move {
            let mut resp = fut.await?;
            if is_oversize(resp.headers()) {
                resp.headers_mut()
                    .insert("grpc-status", HeaderValue::from_static("8"));
            }
            Ok(resp)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_size_error_is_rewritten() {
        let mut h = http::HeaderMap::new();
        h.insert("grpc-status", HeaderValue::from_static("11"));
        h.insert(
            "grpc-message",
            HeaderValue::from_static(
                "Error,%20decoded%20message%20length%20too%20large:%20found%201%20bytes",
            ),
        );
        assert!(is_oversize(&h));
        h.insert("grpc-message", HeaderValue::from_static("something%20else"));
        assert!(!is_oversize(&h));
    }
}
