//! solvr-submap: see ARCHITECTURE.md.
