//! The ASE object taxonomy (29 classes with their `sem_id`, REFERENCE.md section 3), shared by the
//! simulator, the importers and everything that names classes on the wire.

/// Number of classes: `sem_id` is in `0..NUM_CLASSES`.
pub const NUM_CLASSES: usize = 29;

/// ASE class names, indexed by `sem_id`.
pub const ASE_CLASSES: [&str; NUM_CLASSES] = [
    "table",
    "sofa",
    "shelf",
    "chair",
    "bed",
    "floor_mat",
    "exercise_weight",
    "cutlery",
    "container",
    "clock",
    "cart",
    "vase",
    "tent",
    "flower_pot",
    "pillow",
    "mount",
    "lamp",
    "ladder",
    "fan",
    "cabinet",
    "jar",
    "picture_frame",
    "mirror",
    "electronic_device",
    "dresser",
    "clothes_rack",
    "battery_charger",
    "air_conditioner",
    "window",
];

/// The `sem_id` of an ASE class name, if it is one.
pub fn sem_id(name: &str) -> Option<i32> {
    ASE_CLASSES
        .iter()
        .position(|c| *c == name)
        .map(|i| i as i32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sem_ids_follow_reference() {
        assert_eq!(sem_id("table"), Some(0));
        assert_eq!(sem_id("chair"), Some(3));
        assert_eq!(sem_id("picture_frame"), Some(21));
        assert_eq!(sem_id("window"), Some(28));
        assert_eq!(sem_id("unicorn"), None);
    }
}
