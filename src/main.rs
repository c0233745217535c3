//! `ttt`: the tidal-torque command line.

fn main() {}
