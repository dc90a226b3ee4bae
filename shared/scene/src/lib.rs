//! Simulated scene (being written).
