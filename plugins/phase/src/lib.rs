//! Phase-function plug-ins (paper §3.2–3.3).

use nimbus_core::Entry;
use nimbus_illumination::PhaseFunction;
use std::sync::Arc;

/// The registry entries of every phase function, in listing order.
pub fn entries() -> Vec<Entry<Arc<dyn PhaseFunction>>> {
    Vec::new()
}
