//! Optional bearer-token authentication of every RPC.
//!
//! With a token configured (`auth_token_file`), each request must carry the metadata
//! `authorization: Bearer <token>`; anything else is answered UNAUTHENTICATED before the request
//! body is read or any handler runs. The comparison is constant-time (`subtle`), so the answer
//! time does not reveal how much of a guessed token was right. `grpc.health.v1` is checked too,
//! unless `auth_exempt_health` is set (for orchestrator probes that cannot send metadata).

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};

use subtle::ConstantTimeEq;

/// The tower layer (see the module docs); `None` = no authentication.
#[derive(Debug, Clone, Default)]
pub struct AuthLayer {
    token: Option<Arc<[u8]>>,
    exempt_health: bool,
}

impl AuthLayer {
    /// Requires `token` (when `Some`) on every RPC, health included unless `exempt_health`.
    pub fn new(token: Option<String>, exempt_health: bool) -> AuthLayer {
        AuthLayer {
            token: token.map(|t| Arc::from(t.into_bytes().into_boxed_slice())),
            exempt_health,
        }
    }
}

impl<S> tower::Layer<S> for AuthLayer {
    type Service = Auth<S>;
    fn layer(&self, inner: S) -> Auth<S> {
        Auth {
            inner,
            layer: self.clone(),
        }
    }
}

/// The service wrapper of [`AuthLayer`].
#[derive(Debug, Clone)]
pub struct Auth<S> {
    inner: S,
    layer: AuthLayer,
}

/// True when `header` (the `authorization` value) is `Bearer <token>`.
pub fn bearer_matches(header: Option<&[u8]>, token: &[u8]) -> bool {
    let Some(h) = header else {
        return false;
    };
    let Some(given) = h
        .strip_prefix(b"Bearer ")
        .or_else(|| h.strip_prefix(b"bearer "))
    else {
        return false;
    };
    // ct_eq on slices of different lengths is false (in time independent of the content).
    bool::from(given.ct_eq(token))
}

impl<S, B, RB> tower::Service<http::Request<B>> for Auth<S>
where
    S: tower::Service<http::Request<B>, Response = http::Response<RB>>,
    S::Future: Send + 'static,
    RB: Default + Send + 'static,
{
    type Response = http::Response<RB>;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<B>) -> Self::Future {
        if let Some(token) = &self.layer.token {
            let health = req.uri().path().starts_with("/grpc.health.v1.Health/");
            let header = req
                .headers()
                .get(http::header::AUTHORIZATION)
                .map(http::HeaderValue::as_bytes);
            let exempt = self.layer.exempt_health && health;
            if !exempt && !bearer_matches(header, token) {
                let status = tonic::Status::unauthenticated(
                    "missing or wrong bearer token: send the metadata `authorization: Bearer <token>` with the server's token",
                );
                return Box::pin(async move { Ok(status.into_http::<RB>()) });
            }
        }
        let fut = self.inner.call(req);
        Box::pin(fut)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_exact_bearer_token_matches() {
        let t = b"s3cret-token";
        assert!(bearer_matches(Some(b"Bearer s3cret-token"), t));
        assert!(!bearer_matches(Some(b"Bearer s3cret-tokem"), t));
        assert!(!bearer_matches(Some(b"Bearer s3cret-token "), t));
        assert!(!bearer_matches(Some(b"Bearer s3cret"), t));
        assert!(!bearer_matches(Some(b"s3cret-token"), t));
        assert!(!bearer_matches(Some(b"Basic s3cret-token"), t));
        assert!(!bearer_matches(None, t));
    }
}
