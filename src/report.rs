//! TODO(report): filled by its issue work.
