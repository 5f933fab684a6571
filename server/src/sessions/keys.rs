//! Who may control a human slot: a chain of one-use tokens and a reclaim window.
//!
//! Creating a session hands out one token per human slot. A connection that presents a slot's
//! current token takes the slot and is given the token that replaces it (in its `welcome`), so a
//! token that leaked (from a log, a shared link already used) opens nothing. When the
//! controlling connection closes, its last token reclaims the slot for `window`; after that the
//! slot is given up. The times come from the caller, so the rules are tested without a clock.
//! Only the tokens' hashes are kept (`crate::owner::hash`), so a session's snapshot in the store
//! opens no slot.

use std::time::{Duration, Instant};

use proto::snapshot::KeysSnapshot;

use crate::ids::{new_token, secrets_equal};
use crate::owner::hash;

/// Why a token does not open a slot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ClaimError {
    /// The token belongs to no slot of this session.
    Unknown,
    /// The token opened `slot` once already and was replaced.
    Used { slot: usize },
    /// The slot's controller left more than `window` ago.
    Expired { slot: usize, window: Duration },
    /// Another connection controls the slot.
    Taken { slot: usize },
}

/// The replaced tokens of a slot that are still recognised as used (older ones are unknown).
const REMEMBERED: usize = 32;

#[derive(Debug)]
struct Keys {
    /// The hashes of the current token and of the replaced ones.
    current: String,
    used: Vec<String>,
    held: bool,
    released: Option<Instant>,
}

/// The keys of every slot of a session (`None` for a slot no person plays).
#[derive(Debug)]
pub struct SlotKeys {
    slots: Vec<Option<Keys>>,
    window: Duration,
}

impl SlotKeys {
    /// Keys for the slots where `human[i]`; returns them with each human slot's first token.
    pub fn new(human: &[bool], window: Duration) -> (Self, Vec<(usize, String)>) {
        let mut first = Vec::new();
        let slots = human
            .iter()
            .enumerate()
            .map(|(i, &h)| {
                h.then(|| {
                    let token = new_token();
                    let current = hash(&token);
                    first.push((i, token));
                    Keys {
                        current,
                        used: Vec::new(),
                        held: false,
                        released: None,
                    }
                })
            })
            .collect();
        (Self { slots, window }, first)
    }

    /// Takes the slot that `token` opens, at `now`. Returns the slot and the token that replaces
    /// the one presented.
    pub fn claim(&mut self, token: &str, now: Instant) -> Result<(usize, String), ClaimError> {
        let window = self.window;
        let token = hash(token);
        for (slot, keys) in self.slots.iter_mut().enumerate() {
            let Some(k) = keys else { continue };
            if secrets_equal(&k.current, &token) {
                if k.held {
                    return Err(ClaimError::Taken { slot });
                }
                if k.released.is_some_and(|r| now.duration_since(r) > window) {
                    return Err(ClaimError::Expired { slot, window });
                }
                let next = new_token();
                let old = std::mem::replace(&mut k.current, hash(&next));
                if k.used.len() == REMEMBERED {
                    k.used.remove(0);
                }
                k.used.push(old);
                k.held = true;
                k.released = None;
                return Ok((slot, next));
            }
            if k.used.iter().any(|u| secrets_equal(u, &token)) {
                return Err(ClaimError::Used { slot });
            }
        }
        Err(ClaimError::Unknown)
    }

    /// The controller of `slot` left at `now`: its last token reclaims the slot for the window.
    pub fn release(&mut self, slot: usize, now: Instant) {
        if let Some(Some(k)) = self.slots.get_mut(slot) {
            k.held = false;
            k.released = Some(now);
        }
    }

    /// Whether a connection controls `slot` (`None` for a slot no person plays).
    pub fn held(&self, slot: usize) -> Option<bool> {
        self.slots.get(slot)?.as_ref().map(|k| k.held)
    }

    /// Whether `token` is the current token of a slot (without claiming it): a player's proof,
    /// for what a player may ask outside its socket (a rematch).
    pub fn is_current(&self, token: &str) -> bool {
        let token = hash(token);
        self.slots
            .iter()
            .flatten()
            .any(|k| secrets_equal(&k.current, &token))
    }

    /// Each slot's keys (hashes only), for a snapshot.
    pub fn snapshot(&self) -> Vec<Option<KeysSnapshot>> {
        self.slots
            .iter()
            .map(|k| {
                k.as_ref().map(|k| KeysSnapshot {
                    current: k.current.clone(),
                    used: k.used.clone(),
                })
            })
            .collect()
    }

    /// The keys a snapshot kept, at `now`: no slot is held (every player reconnects), and each
    /// slot's current token reclaims it within the window from now.
    pub fn restore(slots: Vec<Option<KeysSnapshot>>, window: Duration, now: Instant) -> Self {
        let slots = slots
            .into_iter()
            .map(|k| {
                k.map(|k| Keys {
                    current: k.current,
                    used: k.used,
                    held: false,
                    released: Some(now),
                })
            })
            .collect();
        Self { slots, window }
    }

    /// Whether every human slot is controlled.
    pub fn all_held(&self) -> bool {
        self.slots.iter().flatten().all(|k| k.held)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const WINDOW: Duration = Duration::from_secs(30);

    fn keys() -> (SlotKeys, String) {
        let (k, first) = SlotKeys::new(&[false, false, true], WINDOW);
        assert_eq!(first.len(), 1);
        assert_eq!(first[0].0, 2);
        (k, first[0].1.clone())
    }

    #[test]
    fn only_a_slot_s_current_token_is_current() {
        let (mut k, first) = keys();
        assert!(k.is_current(&first));
        let (_, next) = k.claim(&first, Instant::now()).unwrap();
        assert!(!k.is_current(&first), "a used token proves nothing");
        assert!(k.is_current(&next));
        assert!(!k.is_current("nope"));
    }

    #[test]
    fn a_token_opens_its_slot_once_and_is_replaced() {
        let (mut k, t0) = keys();
        let now = Instant::now();
        let (slot, t1) = k.claim(&t0, now).unwrap();
        assert_eq!(slot, 2);
        assert_ne!(t0, t1);
        assert_eq!(t1.len(), 32, "128 bits in hex");
        assert_eq!(k.held(2), Some(true));
        assert_eq!(k.held(0), None);
        // While held, the new token is refused as taken; the old one as used.
        assert_eq!(k.claim(&t1, now), Err(ClaimError::Taken { slot: 2 }));
        assert_eq!(k.claim(&t0, now), Err(ClaimError::Used { slot: 2 }));
        k.release(2, now);
        assert_eq!(k.claim(&t0, now), Err(ClaimError::Used { slot: 2 }));
        let (_, t2) = k.claim(&t1, now + Duration::from_secs(5)).unwrap();
        assert_eq!(k.claim(&t1, now), Err(ClaimError::Used { slot: 2 }));
        assert!(k.all_held());
        k.release(2, now);
        assert!(!k.all_held());
        assert_eq!(k.claim(&t2, now).map(|(s, _)| s), Ok(2));
    }

    #[test]
    fn the_reclaim_window_counts_from_the_release() {
        let (mut k, t0) = keys();
        let start = Instant::now();
        // An unused first token does not expire (the session's idle timeout bounds it).
        let (_, t1) = k.claim(&t0, start + Duration::from_secs(3600)).unwrap();
        let left = start + Duration::from_secs(4000);
        k.release(2, left);
        assert!(
            k.claim(&t1, left + WINDOW + Duration::from_millis(1))
                .is_err()
        );
        assert_eq!(
            k.claim(&t1, left + WINDOW + Duration::from_millis(1)),
            Err(ClaimError::Expired {
                slot: 2,
                window: WINDOW
            })
        );
        // Exactly at the end of the window it still reclaims.
        assert!(k.claim(&t1, left + WINDOW).is_ok());
    }

    #[test]
    fn unknown_tokens_open_nothing() {
        let (mut k, t0) = keys();
        let now = Instant::now();
        assert_eq!(k.claim("", now), Err(ClaimError::Unknown));
        assert_eq!(k.claim(&t0[..31], now), Err(ClaimError::Unknown));
        assert_eq!(k.claim(&"0".repeat(32), now), Err(ClaimError::Unknown));
    }

    #[test]
    fn only_the_latest_replaced_tokens_are_remembered() {
        let (mut k, mut t) = keys();
        let now = Instant::now();
        let first = t.clone();
        for _ in 0..=REMEMBERED {
            t = k.claim(&t, now).unwrap().1;
            k.release(2, now);
        }
        assert_eq!(k.claim(&first, now), Err(ClaimError::Unknown));
    }

    /// Restored keys hold no slot, open it with the token that was current, and still refuse
    /// the used ones; the snapshot holds no token, only hashes.
    #[test]
    fn restored_keys_open_their_slot_with_the_current_token_only() {
        let (mut k, t0) = keys();
        let now = Instant::now();
        let (_, t1) = k.claim(&t0, now).unwrap();
        let snap = k.snapshot();
        let text = format!("{snap:?}");
        assert!(!text.contains(&t0) && !text.contains(&t1), "hashes only");
        let mut back = SlotKeys::restore(snap, WINDOW, now);
        assert_eq!(back.held(2), Some(false));
        assert_eq!(back.claim(&t0, now), Err(ClaimError::Used { slot: 2 }));
        let (slot, _) = back.claim(&t1, now + Duration::from_secs(1)).unwrap();
        assert_eq!(slot, 2);
        // Past the window from the restore, the slot is given up.
        let mut late = SlotKeys::restore(k.snapshot(), WINDOW, now);
        assert!(matches!(
            late.claim(&t1, now + 2 * WINDOW),
            Err(ClaimError::Expired { .. })
        ));
    }
}
