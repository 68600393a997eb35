//! solvr-sim: see ARCHITECTURE.md.
