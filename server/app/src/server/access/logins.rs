//! Browser logins: `/api/login` trades a token for a random login id, and the cookie carries
//! only that id. The token itself never leaves the login request — a cookie is sent to every
//! port of the tablet's host, so a cookie holding the token would hand it to any other service
//! there. An id is worth nothing elsewhere, lapses after a shift, and dies at logout or when the
//! server restarts.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use rand::RngCore;

use super::Role;

/// A login lasts a long shift, then asks again.
pub const LOGIN_LIFETIME: Duration = Duration::from_secs(16 * 3600);
/// Logins kept at once; past this the oldest goes (a tablet logs in once a shift).
const MAX_LOGINS: usize = 1024;
/// Random bytes in an id: 256 bits, not guessable by any number of tries.
const ID_BYTES: usize = 32;

struct Login {
    role: Role,
    opened: Instant,
}

#[derive(Default)]
pub struct Logins {
    open: Mutex<HashMap<String, Login>>,
}

impl std::fmt::Debug for Logins {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Logins(…)")
    }
}

impl Logins {
    /// A new login for `role`; its id, for the cookie.
    pub fn open(&self, role: Role) -> String {
        let mut bytes = [0u8; ID_BYTES];
        // ThreadRng: a CSPRNG (ChaCha) seeded and reseeded from the operating system.
        rand::rng().fill_bytes(&mut bytes);
        let id: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        let mut open = self.open.lock().expect("logins lock");
        open.retain(|_, l| l.opened.elapsed() < LOGIN_LIFETIME);
        if open.len() >= MAX_LOGINS
            && let Some(oldest) = open
                .iter()
                .min_by_key(|(_, l)| l.opened)
                .map(|(k, _)| k.clone())
        {
            open.remove(&oldest);
        }
        open.insert(
            id.clone(),
            Login {
                role,
                opened: Instant::now(),
            },
        );
        id
    }

    /// The role a login id was opened with, while it lasts.
    pub fn role_of(&self, id: &str) -> Option<Role> {
        let open = self.open.lock().expect("logins lock");
        open.get(id)
            .filter(|l| l.opened.elapsed() < LOGIN_LIFETIME)
            .map(|l| l.role)
    }

    pub fn close(&self, id: &str) {
        self.open.lock().expect("logins lock").remove(id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_random_and_logins_end_at_logout() {
        let logins = Logins::default();
        let a = logins.open(Role::Viewer);
        let b = logins.open(Role::Operator);
        assert_ne!(a, b);
        assert_eq!(a.len(), 2 * ID_BYTES);
        assert_eq!(logins.role_of(&a), Some(Role::Viewer));
        assert_eq!(logins.role_of(&b), Some(Role::Operator));
        logins.close(&a);
        assert_eq!(logins.role_of(&a), None);
        assert_eq!(logins.role_of("not-an-id"), None);
    }

    #[test]
    fn the_table_is_bounded() {
        let logins = Logins::default();
        let first = logins.open(Role::Viewer);
        for _ in 0..MAX_LOGINS {
            logins.open(Role::Viewer);
        }
        assert_eq!(logins.open.lock().unwrap().len(), MAX_LOGINS);
        assert_eq!(logins.role_of(&first), None, "the oldest went first");
    }
}
