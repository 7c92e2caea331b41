//! Accepting connections: plain TCP or TLS (rustls), each served by hyper's HTTP/1 with a
//! deadline on request headers, a deadline on every write ([`WRITE_STALL_LIMIT`]), at most
//! [`MAX_CONNECTIONS`] at once, a small send buffer, and the peer's address on each request.
//!
//! axum's own `serve` sets no header deadline (a client trickling a request in one byte at a
//! time would hold its connection for ever) and has no TLS, hence this loop; and hyper has no
//! write timeout: a client that asks for a download and never reads it would hold its
//! connection slot for as long as it likes.

use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::task::{Context as TaskContext, Poll};
use std::time::Duration;

use anyhow::Context;
use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Semaphore, watch};
use tokio_rustls::TlsAcceptor;

/// Connections served at once; the next waits in the kernel's backlog.
pub const MAX_CONNECTIONS: usize = 512;
/// A client must have sent its request's headers (or the TLS handshake) within this.
const HEADER_DEADLINE: Duration = Duration::from_secs(10);
/// The kernel's send buffer per connection. Left to itself Linux grows it to megabytes for a
/// client that does not read, and every Fix waiting there would reach the client late while
/// looking fresh; this small one makes a stalled client's send block (and the stream drop it)
/// within a few Fixes. Large downloads still run at tens of MB/s on the site LAN.
pub const SEND_BUFFER_BYTES: usize = 16 * 1024;
/// A write that makes no progress for this long ends its connection: the client is not
/// reading (a download left open, a stalled link). Generous for a site link's hiccups; the
/// live stream drops a stalled client sooner by its own rule.
pub const WRITE_STALL_LIMIT: Duration = Duration::from_secs(20);

/// The connections, for `/metrics`.
#[derive(Debug, Default)]
pub struct Connections {
    pub open: AtomicU64,
    /// Ended because a write made no progress for [`WRITE_STALL_LIMIT`].
    pub write_stalled: AtomicU64,
}

/// Counts a connection while it lives.
struct Open(Arc<Connections>);

impl Open {
    fn new(counts: &Arc<Connections>) -> Open {
        counts.open.fetch_add(1, Ordering::Relaxed);
        Open(Arc::clone(counts))
    }
}

impl Drop for Open {
    fn drop(&mut self) {
        self.0.open.fetch_sub(1, Ordering::Relaxed);
    }
}

/// Serves `app` on `listener` until `stop` turns true; then open requests get `grace`.
pub async fn serve(
    listener: TcpListener,
    tls: Option<TlsAcceptor>,
    app: Router,
    counts: Arc<Connections>,
    mut stop: watch::Receiver<bool>,
    grace: Duration,
) -> anyhow::Result<()> {
    let slots = Arc::new(Semaphore::new(MAX_CONNECTIONS));
    let (closing, _) = watch::channel(false);
    loop {
        let permit = tokio::select! {
            p = slots.clone().acquire_owned() => p.context("the connection slots closed")?,
            _ = stop.wait_for(|s| *s) => break,
        };
        let (tcp, peer) = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok(a) => a,
                Err(e) => {
                    // Out of file descriptors and the like: wait, rather than spin.
                    eprintln!("digsight: accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            },
            _ = stop.wait_for(|s| *s) => break,
        };
        prepare(&tcp);
        let app = app.clone();
        let tls = tls.clone();
        let closing = closing.subscribe();
        let counts = Arc::clone(&counts);
        tokio::spawn(async move {
            let _permit = permit;
            let _open = Open::new(&counts);
            let tcp = WriteDeadline::new(tcp, Arc::clone(&counts));
            match tls {
                None => connection(tcp, peer, app, closing).await,
                Some(acceptor) => {
                    // A failed or slow handshake is the client's problem, not the server's.
                    let handshake = tokio::time::timeout(HEADER_DEADLINE, acceptor.accept(tcp));
                    if let Ok(Ok(stream)) = handshake.await {
                        connection(stream, peer, app, closing).await;
                    }
                }
            }
        });
    }
    let _ = closing.send(true);
    // Wait for the open connections to finish (their permits come back), up to the grace.
    let all = u32::try_from(MAX_CONNECTIONS).unwrap_or(u32::MAX);
    let _ = tokio::time::timeout(grace, slots.acquire_many(all)).await;
    Ok(())
}

fn prepare(tcp: &TcpStream) {
    let _ = tcp.set_nodelay(true);
    let _ = socket2::SockRef::from(tcp).set_send_buffer_size(SEND_BUFFER_BYTES);
}

async fn connection<I>(io: I, peer: SocketAddr, app: Router, mut closing: watch::Receiver<bool>)
where
    I: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new())
        .header_read_timeout(HEADER_DEADLINE);
    let app = TowerToHyperService::new(app);
    // Each request carries its peer's address: the access check counts wrong tokens by it.
    let service = hyper::service::service_fn(move |mut request: hyper::Request<_>| {
        request
            .extensions_mut()
            .insert(super::access::PeerAddr(peer));
        hyper::service::Service::call(&app, request)
    });
    let conn = http
        .serve_connection(TokioIo::new(io), service)
        .with_upgrades();
    tokio::pin!(conn);
    tokio::select! {
        _ = conn.as_mut() => return,
        _ = closing.wait_for(|c| *c) => conn.as_mut().graceful_shutdown(),
    }
    let _ = conn.await;
}

/// A connection whose writes fail once one has waited [`WRITE_STALL_LIMIT`] without progress.
struct WriteDeadline<I> {
    io: I,
    counts: Arc<Connections>,
    /// Running while a write waits; reset by any progress.
    stalled: Option<Pin<Box<tokio::time::Sleep>>>,
}

impl<I> WriteDeadline<I> {
    fn new(io: I, counts: Arc<Connections>) -> Self {
        WriteDeadline {
            io,
            counts,
            stalled: None,
        }
    }

    /// What a write's poll says, with the deadline applied to a `Pending`.
    fn deadline<T>(
        &mut self,
        cx: &mut TaskContext<'_>,
        polled: Poll<std::io::Result<T>>,
    ) -> Poll<std::io::Result<T>> {
        if polled.is_ready() {
            self.stalled = None;
            return polled;
        }
        let timer = self
            .stalled
            .get_or_insert_with(|| Box::pin(tokio::time::sleep(WRITE_STALL_LIMIT)));
        match timer.as_mut().poll(cx) {
            Poll::Pending => Poll::Pending,
            Poll::Ready(()) => {
                self.counts.write_stalled.fetch_add(1, Ordering::Relaxed);
                Poll::Ready(Err(std::io::Error::new(
                    std::io::ErrorKind::TimedOut,
                    "the client took nothing for the write stall limit",
                )))
            }
        }
    }
}

impl<I: AsyncRead + Unpin> AsyncRead for WriteDeadline<I> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.io).poll_read(cx, buf)
    }
}

impl<I: AsyncWrite + Unpin> AsyncWrite for WriteDeadline<I> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        let polled = Pin::new(&mut self.io).poll_write(cx, buf);
        self.deadline(cx, polled)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> Poll<std::io::Result<usize>> {
        let polled = Pin::new(&mut self.io).poll_write_vectored(cx, bufs);
        self.deadline(cx, polled)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut TaskContext<'_>) -> Poll<std::io::Result<()>> {
        let polled = Pin::new(&mut self.io).poll_flush(cx);
        self.deadline(cx, polled)
    }

    fn poll_shutdown(
        mut self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
    ) -> Poll<std::io::Result<()>> {
        let polled = Pin::new(&mut self.io).poll_shutdown(cx);
        self.deadline(cx, polled)
    }
}

/// A TLS acceptor from PEM files: the certificate chain (leaf first) and its private key.
pub fn tls_acceptor(cert: &std::path::Path, key: &std::path::Path) -> anyhow::Result<TlsAcceptor> {
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::{CertificateDer, PrivateKeyDer};
    let chain = CertificateDer::pem_file_iter(cert)
        .and_then(|certs| certs.collect::<Result<Vec<_>, _>>())
        .with_context(|| {
            format!(
                "--tls-cert {}: expected a PEM certificate chain",
                cert.display()
            )
        })?;
    if chain.is_empty() {
        anyhow::bail!("--tls-cert {}: no certificate in the file", cert.display());
    }
    let key = PrivateKeyDer::from_pem_file(key)
        .with_context(|| format!("--tls-key {}: expected a PEM private key", key.display()))?;
    let provider = Arc::new(rustls::crypto::aws_lc_rs::default_provider());
    let config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .context("TLS protocol versions")?
        .with_no_client_auth()
        .with_single_cert(chain, key)
        .context("--tls-cert/--tls-key: the key does not fit the certificate")?;
    Ok(TlsAcceptor::from(Arc::new(config)))
}

/// For the start-up line: where the views are.
pub fn url(addr: SocketAddr, tls: bool) -> String {
    format!("{}://{addr}", if tls { "https" } else { "http" })
}
