//! Who leads the fleet when two coordinators share one store (failover).
//!
//! A coordinator on a shared store ([`crate::postgres`]) leads while it holds the store's
//! lease and follows otherwise. The lease is a row in the database with an expiry set by the
//! database's clock; its holder renews it often and believes it leads only until
//! [`LeaseState::Leading::valid_until`], measured on its own monotonic clock from before it
//! sent the renewal. The database's expiry is never earlier than that, so two coordinators
//! never both believe they lead, and no two hosts' clocks are ever compared.
//!
//! Each takeover raises the lease's epoch. The leader stamps every command it sends with it
//! and announces it ([`proto::LeaderNotice`]); robots refuse commands from older epochs, and
//! the store refuses a commit from anyone but the lease's live holder. So a leader that was
//! paused and deposed can neither drive a robot nor write the state when it resumes.
//!
//! A coordinator without a shared store (memory, SQLite) is [`Role::Solo`]: it always leads,
//! and its commands carry no epoch.

use std::time::Instant;

use serde::Serialize;
use tokio::sync::watch;

use proto::LeaderNotice;

use crate::store::StoreInfo;

/// How a standby's refusal names the leader: its API address, else its name.
pub fn leader_address(leader: &LeaderNotice) -> String {
    leader.api.clone().unwrap_or_else(|| leader.leader.clone())
}

/// What the lease holds for this coordinator, as its lease keeper last saw it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LeaseState {
    /// This coordinator holds the lease with `epoch`, and may lead until `valid_until`
    /// (this host's monotonic clock) unless it is renewed before.
    Leading {
        /// The lease's epoch.
        epoch: u64,
        /// Until when this coordinator may act as the leader.
        valid_until: Instant,
    },
    /// Another coordinator leads (`Some`), or none does as far as this one knows.
    Following {
        /// Who leads.
        leader: Option<LeaderNotice>,
    },
}

impl LeaseState {
    /// The epoch this coordinator leads with at `now`, if it does.
    pub fn leading_epoch(&self, now: Instant) -> Option<u64> {
        match self {
            LeaseState::Leading { epoch, valid_until } if now < *valid_until => Some(*epoch),
            _ => None,
        }
    }
}

/// A coordinator's part in its fleet, as `GET /api/coordinator` shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// The only coordinator of its store (memory or SQLite): it leads, without an epoch.
    Solo,
    /// It holds the shared store's lease and drives the fleet.
    Leader,
    /// It follows the leader's stored state, serves reads and refuses writes (503).
    Standby,
}

/// `GET /api/coordinator`: which coordinator this is, whether it leads, and its store.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, utoipa::ToSchema)]
pub struct CoordinatorInfo {
    /// This coordinator's name (the `sender` of its commands).
    pub name: String,
    /// Its role now.
    pub role: Role,
    /// The epoch it leads with (leader only).
    pub epoch: Option<u64>,
    /// Who leads, as its notice on `fleet/v1/coordinator/leader` says: this coordinator
    /// when it leads, the other one when it stands by (`None` when nobody holds a live
    /// lease, or for a solo coordinator).
    pub leader: Option<LeaderNotice>,
    /// Where the fleet state is kept; `None` when it is only in memory.
    pub store: Option<StoreInfo>,
}

/// The lease's side that the event loop reads: the keeper's latest [`LeaseState`].
#[derive(Debug, Clone)]
pub struct Leadership {
    /// Updated by the lease keeper.
    pub state: watch::Receiver<LeaseState>,
    /// This coordinator as the lease names it (its epoch is the lease's).
    pub me: LeaderNotice,
}
