//! The embedded demo universe.
