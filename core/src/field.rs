//! Periodic cubic grids and their 3-D FFTs.
