//! What keeps a login flood from costing memory or CPU (issue 11, defect 6): every attempt is
//! counted per user name and per address before its password is looked at ([`LoginLimiter`]),
//! and at most [`HashGate::RUNNING`] argon2 computations run at once with at most
//! [`HashGate::WAITING`] waiting behind them ([`HashGate`]); beyond that a login is refused at
//! once. Memory for password checks is so bounded by `RUNNING` x the argon2 memory cost
//! (19 MiB each), whatever the flood.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The rate limiter's window: at most `per_minute` logins per key within any such span.
pub const LOGIN_WINDOW: Duration = Duration::from_secs(60);
/// Logins admitted per user name and per address within [`LOGIN_WINDOW`] by default.
pub const DEFAULT_LOGINS_PER_MINUTE: u32 = 5;
/// Keys kept at most (each holds at most `per_minute` instants); when full, a login whose keys
/// are new is refused like a limited one until old keys age out.
const MAX_KEYS: usize = 100_000;

/// Login attempts, successful or not, per key (`user:NAME`, `ip:ADDR`) in a sliding window.
pub struct LoginLimiter {
    per_minute: u32,
    state: Mutex<Window>,
    /// Since the server started (for `GET /metrics`): logins refused for a wrong name or
    /// password, and logins refused by the limit.
    pub failures: std::sync::atomic::AtomicU64,
    pub limited: std::sync::atomic::AtomicU64,
}

struct Window {
    admitted: HashMap<String, VecDeque<Instant>>,
    pruned: Instant,
}

impl LoginLimiter {
    /// At most `per_minute` logins per key within [`LOGIN_WINDOW`] (0 is taken as 1).
    pub fn new(per_minute: u32) -> LoginLimiter {
        LoginLimiter {
            per_minute: per_minute.max(1),
            state: Mutex::new(Window {
                admitted: HashMap::new(),
                pruned: Instant::now(),
            }),
            failures: Default::default(),
            limited: Default::default(),
        }
    }

    /// The keys of a login: its user name (the first 64 characters: no valid name is longer)
    /// and its address.
    pub fn keys(username: &str, ip: std::net::IpAddr) -> [String; 2] {
        let name: String = username.chars().take(64).collect();
        [format!("user:{name}"), format!("ip:{ip}")]
    }

    /// Count an attempt against every key, or refuse it (counting nothing) with the time until
    /// the oldest attempt of a full key leaves the window.
    pub fn admit(&self, keys: &[String]) -> Result<(), Duration> {
        let now = Instant::now();
        let mut w = self.state.lock().unwrap_or_else(|p| p.into_inner());
        // Age out whole keys at most once a second (the walk is over every key).
        if now.duration_since(w.pruned) >= Duration::from_secs(1) || w.admitted.len() >= MAX_KEYS {
            w.admitted.retain(|_, times| {
                age_out(times, now);
                !times.is_empty()
            });
            w.pruned = now;
        }
        let mut wait = Duration::ZERO;
        let mut new_keys = 0;
        for k in keys {
            match w.admitted.get_mut(k) {
                Some(times) => {
                    age_out(times, now);
                    if times.len() >= self.per_minute as usize {
                        let oldest = times.front().copied().unwrap_or(now);
                        wait = wait.max(LOGIN_WINDOW.saturating_sub(now.duration_since(oldest)));
                    }
                }
                None => new_keys += 1,
            }
        }
        if wait == Duration::ZERO && w.admitted.len() + new_keys > MAX_KEYS {
            wait = Duration::from_secs(1);
        }
        if wait > Duration::ZERO {
            return Err(wait);
        }
        for k in keys {
            w.admitted.entry(k.clone()).or_default().push_back(now);
        }
        Ok(())
    }
}

/// Drop a key's attempts that have left the window.
fn age_out(times: &mut VecDeque<Instant>, now: Instant) {
    while times
        .front()
        .is_some_and(|t| now.duration_since(*t) >= LOGIN_WINDOW)
    {
        times.pop_front();
    }
}

/// Password hashing (argon2) off the async threads, at most [`HashGate::RUNNING`] at once and
/// [`HashGate::WAITING`] queued: one more is refused at once ([`Busy`]).
pub struct HashGate {
    permits: Arc<tokio::sync::Semaphore>,
    /// Running plus waiting.
    inside: AtomicUsize,
    /// Computations finished since the start.
    done: Arc<AtomicU64>,
}

/// The hash gate is full: answer 503 at once.
#[derive(Debug, PartialEq, Eq)]
pub struct Busy;

impl Default for HashGate {
    fn default() -> Self {
        HashGate {
            permits: Arc::new(tokio::sync::Semaphore::new(Self::RUNNING)),
            inside: AtomicUsize::new(0),
            done: Arc::new(AtomicU64::new(0)),
        }
    }
}

/// Counts one request inside the gate until dropped (also when the request is abandoned).
struct Inside<'a>(&'a AtomicUsize);

impl Drop for Inside<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

impl HashGate {
    /// Hash computations running at once (each takes the argon2 memory cost, 19 MiB).
    pub const RUNNING: usize = 2;
    /// Requests waiting for a turn; one more is refused.
    pub const WAITING: usize = 16;

    /// Run `f` (a password hash or check) on a blocking thread when a turn is free. The turn
    /// is held until `f` returns, even if the caller goes away meanwhile, so that no more than
    /// [`Self::RUNNING`] computations ever run.
    pub async fn run<R: Send + 'static>(
        &self,
        f: impl FnOnce() -> R + Send + 'static,
    ) -> Result<R, Busy> {
        if self.inside.fetch_add(1, Ordering::AcqRel) >= Self::RUNNING + Self::WAITING {
            self.inside.fetch_sub(1, Ordering::AcqRel);
            return Err(Busy);
        }
        let _inside = Inside(&self.inside);
        let permit = self
            .permits
            .clone()
            .acquire_owned()
            .await
            .map_err(|_| Busy)?;
        let done = self.done.clone();
        tokio::task::spawn_blocking(move || {
            let r = f();
            drop(permit);
            done.fetch_add(1, Ordering::AcqRel);
            r
        })
        .await
        .map_err(|_| Busy)
    }

    /// Computations finished since the start.
    pub fn completed(&self) -> u64 {
        self.done.load(Ordering::Acquire)
    }

    /// Computations running now.
    pub fn running(&self) -> usize {
        Self::RUNNING - self.permits.available_permits()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::{IpAddr, Ipv4Addr};

    #[test]
    fn every_attempt_counts_and_a_full_key_refuses_with_the_wait() {
        let l = LoginLimiter::new(5);
        let ip = IpAddr::V4(Ipv4Addr::LOCALHOST);
        for _ in 0..5 {
            l.admit(&LoginLimiter::keys("admin", ip)).unwrap();
        }
        let wait = l.admit(&LoginLimiter::keys("admin", ip)).unwrap_err();
        assert!(
            wait > Duration::from_secs(58) && wait <= LOGIN_WINDOW,
            "{wait:?}"
        );
        // The address is full too: another name from it is refused ...
        l.admit(&LoginLimiter::keys("other", ip)).unwrap_err();
        // ... and a refused attempt counted nothing: the name "other" is unused elsewhere.
        let ip2 = IpAddr::V4(Ipv4Addr::new(127, 0, 0, 2));
        for _ in 0..5 {
            l.admit(&LoginLimiter::keys("other", ip2)).unwrap();
        }
        l.admit(&LoginLimiter::keys("other", ip2)).unwrap_err();
        // The user "admin" is full from any address.
        let ip3 = IpAddr::V4(Ipv4Addr::new(127, 0, 0, 3));
        l.admit(&LoginLimiter::keys("admin", ip3)).unwrap_err();
    }

    #[test]
    fn a_long_name_is_one_key_of_64_characters() {
        let [user, _] = LoginLimiter::keys(&"x".repeat(10_000), IpAddr::V4(Ipv4Addr::LOCALHOST));
        assert_eq!(user.len(), "user:".len() + 64);
    }

    /// 64 callers at once: 2 run, 16 wait, the rest are refused at once; never more than 2
    /// run together.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_gate_runs_two_queues_sixteen_and_refuses_the_rest() {
        let gate = Arc::new(HashGate::default());
        let running = Arc::new(AtomicUsize::new(0));
        let most = Arc::new(AtomicUsize::new(0));
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        let release_rx = Arc::new(Mutex::new(release_rx));
        let mut calls = Vec::new();
        for _ in 0..64 {
            let (gate, running, most, rx) = (
                gate.clone(),
                running.clone(),
                most.clone(),
                release_rx.clone(),
            );
            calls.push(tokio::spawn(async move {
                gate.run(move || {
                    let now = running.fetch_add(1, Ordering::SeqCst) + 1;
                    most.fetch_max(now, Ordering::SeqCst);
                    // Held until the test lets one go.
                    let _ = rx.lock().unwrap().recv();
                    running.fetch_sub(1, Ordering::SeqCst);
                })
                .await
            }));
        }
        // Wait until every call has decided: 18 inside the gate (2 running and held, 16
        // waiting for a turn), the rest answered.
        while !(gate.inside.load(Ordering::SeqCst) == HashGate::RUNNING + HashGate::WAITING
            && running.load(Ordering::SeqCst) == HashGate::RUNNING
            && calls.iter().filter(|c| c.is_finished()).count()
                == 64 - HashGate::RUNNING - HashGate::WAITING)
        {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        assert_eq!(gate.running(), HashGate::RUNNING);
        for _ in 0..64 {
            let _ = release_tx.send(());
        }
        drop(release_tx);
        let mut refused = 0;
        for c in calls {
            if c.await.unwrap() == Err(Busy) {
                refused += 1;
            }
        }
        assert_eq!(refused, 64 - HashGate::RUNNING - HashGate::WAITING);
        assert!(most.load(Ordering::SeqCst) <= HashGate::RUNNING, "{most:?}");
        assert_eq!(gate.running(), 0);
        assert_eq!(gate.inside.load(Ordering::SeqCst), 0);
    }
}
