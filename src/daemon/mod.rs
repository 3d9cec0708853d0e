//! TODO(daemon): filled by its issue work.
