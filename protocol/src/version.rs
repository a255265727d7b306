//! The protocol version, exchanged in HTTP headers on every request and answer of
//! `/api/jobs/*`, so that an incompatible pair says so at once instead of failing request
//! after request.
//!
//! - The worker sends [`HEADER`]`: CURRENT` with every request; the coordinator answers
//!   every one of them with its own [`HEADER`] and the oldest worker version it accepts
//!   ([`OLDEST_HEADER`]).
//! - A peer that sends no header speaks version 1 ([`UNVERSIONED`]): the workers and
//!   coordinators before this exchange. Headers pass through such a peer unread, and the
//!   bodies of this version are those of version 1, so the pair keeps working.
//! - The coordinator refuses a worker older than its [`OLDEST`] with 426 Upgrade Required
//!   naming the header. A worker refuses a coordinator older than its [`OLDEST`], or one
//!   whose oldest accepted version is above its [`CURRENT`]: it stops with one line and a
//!   non-zero exit.
//!
//! Version history: 1, the bodies of the first version (no header); 2, the same bodies with
//! the version headers.

/// The version this build speaks.
pub const CURRENT: u32 = 2;

/// The oldest peer version this build works with, in either role.
pub const OLDEST: u32 = 1;

/// The version of a peer that sends no [`HEADER`].
pub const UNVERSIONED: u32 = 1;

/// The header of the sender's version (requests and answers).
pub const HEADER: &str = "x-sweep-protocol";

/// The header of the oldest worker version a coordinator accepts (answers).
pub const OLDEST_HEADER: &str = "x-sweep-protocol-oldest";

/// Why a pair cannot talk.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Mismatch {
    /// The header is not a version number.
    #[error("{header}: {value:?} is not a protocol version (an integer)")]
    Unreadable { header: &'static str, value: String },
    /// The peer is older than the oldest version this build accepts.
    #[error("the peer speaks protocol v{peer}, older than v{OLDEST}, the oldest this build (v{CURRENT}) accepts")]
    TooOld { peer: u32 },
    /// The coordinator accepts only workers newer than this one.
    #[error("the coordinator speaks protocol v{coordinator} and accepts workers of v{oldest} or newer; this worker speaks v{CURRENT}")]
    WorkerTooOld { coordinator: u32, oldest: u32 },
}

/// The version in a header's value: [`UNVERSIONED`] when absent.
pub fn parse(header: &'static str, value: Option<&str>) -> Result<u32, Mismatch> {
    match value {
        None => Ok(UNVERSIONED),
        Some(v) => match v.trim().parse::<u32>() {
            Ok(n) => Ok(n),
            Err(_) => Err(Mismatch::Unreadable {
                header,
                value: v.chars().take(40).collect(),
            }),
        },
    }
}

/// The coordinator's check of a worker of version `worker`: a newer worker is accepted (it
/// knows what it can talk to, and checks the coordinator's answer itself).
pub fn coordinator_accepts(worker: u32) -> Result<(), Mismatch> {
    if worker < OLDEST {
        return Err(Mismatch::TooOld { peer: worker });
    }
    Ok(())
}

/// The worker's check of a coordinator that answered `coordinator` and `oldest`.
pub fn worker_accepts(coordinator: u32, oldest: u32) -> Result<(), Mismatch> {
    if coordinator < OLDEST {
        return Err(Mismatch::TooOld { peer: coordinator });
    }
    if oldest > CURRENT {
        return Err(Mismatch::WorkerTooOld {
            coordinator,
            oldest,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unversioned_peer_is_version_1_and_compatible_both_ways() {
        let v = parse(HEADER, None).unwrap();
        assert_eq!(v, 1);
        assert!(coordinator_accepts(v).is_ok());
        assert!(worker_accepts(v, parse(OLDEST_HEADER, None).unwrap()).is_ok());
    }

    #[test]
    fn incompatible_pairs_are_named() {
        assert_eq!(coordinator_accepts(0), Err(Mismatch::TooOld { peer: 0 }));
        assert!(matches!(
            worker_accepts(CURRENT + 7, CURRENT + 1),
            Err(Mismatch::WorkerTooOld { .. })
        ));
        // A newer coordinator that still accepts this worker is fine.
        assert!(worker_accepts(CURRENT + 7, CURRENT).is_ok());
        assert!(matches!(
            parse(HEADER, Some("two")),
            Err(Mismatch::Unreadable { .. })
        ));
        assert_eq!(parse(HEADER, Some(" 3 ")), Ok(3));
    }
}
