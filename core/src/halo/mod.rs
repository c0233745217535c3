//! Haloes (§3 of the paper): friends-of-friends groups at the selection snapshot, iterative
//! unbinding, and the catalogue with its selection cut.

pub mod fof;
pub mod tree;
pub mod unbind;
