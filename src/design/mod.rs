//! TODO(design): filled by its issue work.
