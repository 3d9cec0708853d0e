//! TODO(model): filled by its issue work.
