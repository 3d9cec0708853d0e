//! TODO(plan): filled by its issue work.
