//! solvr-io: see ARCHITECTURE.md.
