//! Wrong credentials, counted per client address: each costs the caller a pause, and a client
//! that offers [`MAX_STRIKES`] wrong ones within [`WINDOW`] is refused (429) on every request
//! that carries credentials for [`BLOCK`] — right ones too, so the block is no oracle. Failures
//! are logged (the address and where the credential came, never the credential), once when a
//! client starts failing and once when it is blocked, so a guessing client cannot flood the log.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Wrong credentials a client may offer within [`WINDOW`] before it is blocked.
pub const MAX_STRIKES: u32 = 10;
pub const WINDOW: Duration = Duration::from_secs(60);
pub const BLOCK: Duration = Duration::from_secs(60);
/// Every wrong credential costs its caller this long.
pub const FAILURE_DELAY: Duration = Duration::from_millis(300);
/// Client addresses remembered at once (a flood of addresses must not grow the table).
const MAX_CLIENTS: usize = 4096;

#[derive(Debug)]
struct Record {
    window_start: Instant,
    strikes: u32,
    blocked_until: Option<Instant>,
}

impl Record {
    fn lapsed(&self, now: Instant) -> bool {
        let window_over = now.duration_since(self.window_start) >= WINDOW;
        let block_over = self.blocked_until.is_none_or(|t| now >= t);
        window_over && block_over
    }
}

#[derive(Debug, Default)]
pub struct Strikes {
    clients: Mutex<HashMap<IpAddr, Record>>,
    /// Every wrong credential since the start, for `/metrics`.
    pub total: AtomicU64,
}

impl Strikes {
    /// How much longer `client` is blocked, if it is.
    pub fn blocked(&self, client: IpAddr) -> Option<Duration> {
        let client = key(client);
        let now = Instant::now();
        let clients = self.clients.lock().expect("strikes lock");
        let until = clients.get(&client)?.blocked_until?;
        until.checked_duration_since(now).filter(|d| !d.is_zero())
    }

    /// Counts a wrong credential from `client`; `how` says where it came (`Authorization
    /// header`, `cookie`, `login`).
    pub fn strike(&self, client: IpAddr, how: &str) {
        self.total.fetch_add(1, Ordering::Relaxed);
        let client = key(client);
        let now = Instant::now();
        let mut clients = self.clients.lock().expect("strikes lock");
        if clients.len() >= MAX_CLIENTS {
            clients.retain(|_, r| !r.lapsed(now));
            if clients.len() >= MAX_CLIENTS {
                // A flood of addresses: forget them all rather than grow without bound.
                clients.clear();
            }
        }
        let record = clients.entry(client).or_insert(Record {
            window_start: now,
            strikes: 0,
            blocked_until: None,
        });
        if record.lapsed(now) {
            *record = Record {
                window_start: now,
                strikes: 0,
                blocked_until: None,
            };
        }
        record.strikes += 1;
        if record.strikes == 1 {
            eprintln!("digsight: access: a wrong credential from {client} ({how})");
        }
        if record.strikes == MAX_STRIKES {
            record.blocked_until = Some(now + BLOCK);
            eprintln!(
                "digsight: access: {client} offered {MAX_STRIKES} wrong credentials within {} s: \
                 refused for {} s",
                WINDOW.as_secs(),
                BLOCK.as_secs()
            );
        }
    }
}

/// The unit counted: one IPv4 address, or one IPv6 /64 (one host can hold a whole /64).
fn key(ip: IpAddr) -> IpAddr {
    match ip {
        IpAddr::V4(_) => ip,
        IpAddr::V6(v6) => {
            let bits = u128::from(v6) & !((1u128 << 64) - 1);
            IpAddr::V6(bits.into())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_client_is_blocked_after_its_strikes_and_others_are_not() {
        let strikes = Strikes::default();
        let guesser: IpAddr = "192.0.2.7".parse().unwrap();
        let other: IpAddr = "192.0.2.8".parse().unwrap();
        for n in 1..MAX_STRIKES {
            strikes.strike(guesser, "test");
            assert_eq!(strikes.blocked(guesser), None, "after {n}");
        }
        strikes.strike(guesser, "test");
        let left = strikes.blocked(guesser).expect("blocked");
        assert!(left > BLOCK - Duration::from_secs(5) && left <= BLOCK);
        assert_eq!(strikes.blocked(other), None);
        assert_eq!(
            strikes.total.load(Ordering::Relaxed),
            u64::from(MAX_STRIKES)
        );
        // Another address of the same IPv6 /64 is the same client.
        let v6 = |s: &str| s.parse::<IpAddr>().unwrap();
        for _ in 0..MAX_STRIKES {
            strikes.strike(v6("2001:db8::1"), "test");
        }
        assert!(strikes.blocked(v6("2001:db8::ffff:2")).is_some());
        assert!(strikes.blocked(v6("2001:db8:0:1::1")).is_none());
    }

    #[test]
    fn the_table_stays_bounded() {
        let strikes = Strikes::default();
        for i in 0..(MAX_CLIENTS as u32 + 10) {
            strikes.strike(IpAddr::from(i.to_be_bytes()), "test");
        }
        assert!(strikes.clients.lock().unwrap().len() <= MAX_CLIENTS);
    }
}
