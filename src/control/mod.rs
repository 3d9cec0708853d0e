//! TODO(control): filled by its issue work.
