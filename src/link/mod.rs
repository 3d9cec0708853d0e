//! TODO(link): filled by its issue work.
