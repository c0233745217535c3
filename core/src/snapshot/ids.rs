//! Matching particles across snapshots by ID.

use super::SnapshotError;

/// ID → particle index of one snapshot. Contiguous ID ranges (every lattice IC generator's) use a
/// dense table; anything else a sorted list searched by bisection.
#[derive(Debug, Clone)]
pub struct IdIndex {
    lookup: Lookup,
}

#[derive(Debug, Clone)]
enum Lookup {
    Dense { first: u64, index: Vec<u32> },
    Sorted(Vec<(u64, u32)>),
}

impl IdIndex {
    /// Indexes `ids`.
    ///
    /// # Errors
    /// [`SnapshotError::Invalid`] for a duplicate ID (naming it) or more than 2³² − 1 particles.
    pub fn new(ids: &[u64]) -> Result<Self, SnapshotError> {
        if ids.len() >= u32::MAX as usize {
            return Err(SnapshotError::Invalid(format!(
                "{} particles are too many to index",
                ids.len()
            )));
        }
        let duplicate =
            |id: u64| SnapshotError::Invalid(format!("particle ID {id} occurs more than once"));
        let (Some(&min), Some(&max)) = (ids.iter().min(), ids.iter().max()) else {
            return Ok(Self {
                lookup: Lookup::Sorted(Vec::new()),
            });
        };
        if max - min < ids.len() as u64 {
            let mut index = vec![u32::MAX; (max - min + 1) as usize];
            for (i, &id) in ids.iter().enumerate() {
                let slot = &mut index[(id - min) as usize];
                if *slot != u32::MAX {
                    return Err(duplicate(id));
                }
                *slot = i as u32;
            }
            return Ok(Self {
                lookup: Lookup::Dense { first: min, index },
            });
        }
        let mut sorted: Vec<(u64, u32)> = ids
            .iter()
            .enumerate()
            .map(|(i, &id)| (id, i as u32))
            .collect();
        sorted.sort_unstable();
        if let Some(w) = sorted.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(duplicate(w[0].0));
        }
        Ok(Self {
            lookup: Lookup::Sorted(sorted),
        })
    }

    /// The index of particle `id`, if present.
    pub fn get(&self, id: u64) -> Option<usize> {
        match &self.lookup {
            Lookup::Dense { first, index } => {
                let slot = *index.get(usize::try_from(id.checked_sub(*first)?).ok()?)?;
                (slot != u32::MAX).then_some(slot as usize)
            }
            Lookup::Sorted(v) => v
                .binary_search_by_key(&id, |e| e.0)
                .ok()
                .map(|k| v[k].1 as usize),
        }
    }

    /// The indices of `ids` in this snapshot.
    ///
    /// # Errors
    /// [`SnapshotError::Inconsistent`] naming the first ID that this snapshot does not hold (the
    /// snapshots do not belong to the same simulation, or particles were lost).
    pub fn indices_of(&self, ids: &[u64], what: &str) -> Result<Vec<usize>, SnapshotError> {
        ids.iter()
            .map(|&id| {
                self.get(id).ok_or_else(|| {
                    SnapshotError::Inconsistent(format!("particle ID {id} is missing from {what}"))
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_and_sparse_ids_are_found_and_duplicates_refused() {
        let dense = IdIndex::new(&[5, 3, 4, 7, 6]).unwrap();
        assert_eq!(dense.get(3), Some(1));
        assert_eq!(dense.get(7), Some(3));
        assert_eq!(dense.get(2), None);
        assert_eq!(dense.get(8), None);
        let sparse = IdIndex::new(&[1 << 40, 17, 99]).unwrap();
        assert_eq!(sparse.get(1 << 40), Some(0));
        assert_eq!(sparse.get(99), Some(2));
        assert_eq!(sparse.get(18), None);
        assert!(
            IdIndex::new(&[1, 2, 2])
                .unwrap_err()
                .to_string()
                .contains("ID 2")
        );
        assert!(
            IdIndex::new(&[1, 1 << 40, 1 << 40])
                .unwrap_err()
                .to_string()
                .contains("more than once")
        );
        let err = dense
            .indices_of(&[3, 42], "the IC snapshot")
            .unwrap_err()
            .to_string();
        assert!(err.contains("42") && err.contains("IC snapshot"), "{err}");
    }
}
