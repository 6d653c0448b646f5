//! What a viewer shows, without any I/O of its own: the scene view kept from the bus topics
//! ([`view`]), the same scene in Foxglove's well-known schemas ([`schemas`]), the payloads of the
//! built-in web page ([`web`]), and Foxglove-ready MCAP files made from recordings ([`export`]).

pub mod export;
pub mod schemas;
pub mod view;
pub mod web;

pub use export::{ExportSummary, export_foxglove};
pub use schemas::{Channel, EmitOptions, Emitted, Emitter};
pub use view::{BoxView, SceneView, ViewInput};
pub use web::ServerCounters;
