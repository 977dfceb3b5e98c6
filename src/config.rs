//! Run configuration (JSON files under configs/).
