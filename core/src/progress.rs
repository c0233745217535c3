//! Progress reporting and cancellation for long computations.
//!
//! The core never looks at a clock or a thread: callers hand in a [`Progress`] and long loops
//! report a stage and a fraction done, and stop with [`Cancelled`] when asked to.

/// Receives progress reports and answers whether to stop. Implementations must be cheap: the
/// core calls them from inside parallel loops, at most a few thousand times per stage.
pub trait Progress: Sync {
    /// `fraction` of `stage` is done (0 to 1).
    fn report(&self, stage: &str, fraction: f64) {
        let _ = (stage, fraction);
    }

    /// Whether the caller wants the computation to stop.
    fn is_cancelled(&self) -> bool {
        false
    }

    /// `Err(Cancelled)` once cancellation has been requested.
    ///
    /// # Errors
    /// [`Cancelled`] when [`Progress::is_cancelled`] is true.
    fn check(&self) -> Result<(), Cancelled> {
        if self.is_cancelled() {
            Err(Cancelled)
        } else {
            Ok(())
        }
    }
}

/// A [`Progress`] that ignores reports and never cancels.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoProgress;

impl Progress for NoProgress {}

/// Passes cancellation through and drops reports: for a step run many times inside a stage
/// that reports its own progress (one halo's unbinding inside the catalogue's), whose own
/// reports would interleave with the stage's.
#[derive(Clone, Copy)]
pub struct CancelOnly<'a>(pub &'a dyn Progress);

impl Progress for CancelOnly<'_> {
    fn is_cancelled(&self) -> bool {
        self.0.is_cancelled()
    }
}

/// The computation was cancelled through its [`Progress`] handle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("cancelled")]
pub struct Cancelled;
