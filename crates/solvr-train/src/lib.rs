//! solvr-train: see ARCHITECTURE.md.
