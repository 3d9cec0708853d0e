//! MAVLink <-> domain conversions.
