//! solvr-place: see ARCHITECTURE.md.
