//! TODO(allocation): filled by its issue work.
