//! TODO(supervisor): filled by its issue work.
