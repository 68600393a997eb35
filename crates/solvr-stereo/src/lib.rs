//! solvr-stereo: see ARCHITECTURE.md.
