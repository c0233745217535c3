//! A Barnes–Hut octree for the softened gravitational potential of a particle set.
