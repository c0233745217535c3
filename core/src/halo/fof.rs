//! Periodic friends-of-friends (Davis et al. 1985): two particles closer than or equal to the
//! linking length (minimum image) are friends; groups are the connected components.

use thiserror::Error;

use crate::progress::{Cancelled, Progress};

/// Invalid FoF input.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FofError {
    /// A parameter or input is out of range; the message names it.
    #[error("invalid friends-of-friends input {field}: {detail}")]
    Invalid {
        /// Parameter name.
        field: &'static str,
        /// What is wrong.
        detail: String,
    },
    /// Cancelled through the progress handle.
    #[error(transparent)]
    Cancelled(#[from] Cancelled),
}

/// The linking length.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkingLength {
    /// b times the mean inter-particle spacing L/N^(1/3) (the paper: b = 0.2).
    Relative(f64),
    /// An absolute comoving length, Mpc/h.
    Absolute(f64),
}

/// Validated FoF parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FofParams {
    linking_length: LinkingLength,
    min_group: usize,
}

impl FofParams {
    /// Parameters with the given linking length; groups smaller than `min_group` (≥ 1) are not
    /// returned.
    ///
    /// # Errors
    /// A linking length that is not positive and finite, or `min_group` = 0.
    pub fn new(linking_length: LinkingLength, min_group: usize) -> Result<Self, FofError> {
        let _ = (linking_length, min_group);
        todo!()
    }

    /// The linking length asked for.
    pub fn linking_length(&self) -> LinkingLength {
        self.linking_length
    }

    /// The smallest group returned.
    pub fn min_group(&self) -> usize {
        self.min_group
    }

    /// The absolute linking length in Mpc/h for `n_particles` in a box of side `box_size`.
    pub fn absolute_length(&self, n_particles: usize, box_size: f64) -> f64 {
        let _ = (n_particles, box_size);
        todo!()
    }
}

/// FoF groups in compressed form: group g's members are `members[offsets[g]..offsets[g + 1]]`,
/// as indices into the input arrays.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FofGroups {
    /// Start of each group in `members`, plus a final entry equal to `members.len()`.
    pub offsets: Vec<usize>,
    /// Particle indices, each group's sorted by particle ID.
    pub members: Vec<usize>,
}

impl FofGroups {
    /// Number of groups.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// Whether there are no groups.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Members of group `g` (indices into the input).
    ///
    /// # Panics
    /// If `g >= self.len()`.
    pub fn group(&self, g: usize) -> &[usize] {
        &self.members[self.offsets[g]..self.offsets[g + 1]]
    }
}

/// The friends-of-friends groups of `pos` (comoving, any values: they are wrapped into the box)
/// in a periodic box of side `box_size`. Groups of at least `params.min_group()` members are
/// returned sorted by size, largest first, ties broken by the smallest member ID; members of a
/// group sorted by ID. The result depends only on the set of (ID, position) pairs: not on their
/// order, the thread count, or a rigid periodic translation.
///
/// # Errors
/// Mismatched `pos`/`ids` lengths, duplicate IDs, a non-positive box, non-finite positions, a
/// linking length of half the box or more, or cancellation.
pub fn find_groups(
    pos: &[[f64; 3]],
    ids: &[u64],
    box_size: f64,
    params: &FofParams,
    progress: &dyn Progress,
) -> Result<FofGroups, FofError> {
    let _ = (pos, ids, box_size, params, progress);
    todo!()
}
