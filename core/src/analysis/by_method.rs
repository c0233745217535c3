//! Values kept per shear method, keyed by the [`ShearMethod`] enum: what the pipeline runs
//! for every method is looked up by the enum, never by position or by name.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::spec::ShearMethod;

/// One value per shear method that has one; serialized as a map from the method's name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ByMethod<T>(BTreeMap<ShearMethod, T>);

impl<T> Default for ByMethod<T> {
    fn default() -> Self {
        Self(BTreeMap::new())
    }
}

impl<T: Copy> ByMethod<T> {
    /// The value of `method`, if it has one.
    pub fn get(&self, method: ShearMethod) -> Option<T> {
        self.0.get(&method).copied()
    }

    /// Sets the value of `method`, or clears it for `None`.
    pub fn set(&mut self, method: ShearMethod, value: Option<T>) {
        match value {
            Some(v) => self.0.insert(method, v),
            None => self.0.remove(&method),
        };
    }

    /// The methods with a value, in the enum's order.
    pub fn iter(&self) -> impl Iterator<Item = (ShearMethod, T)> + '_ {
        self.0.iter().map(|(m, v)| (*m, *v))
    }
}
