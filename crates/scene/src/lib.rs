//! Scene state: tracked boxes and fused surfaces.
