//! The ASE object taxonomy (29 classes, `sem_id`, REFERENCE.md section 3) and the mapping of
//! other category names (ADT `instances.json` categories, AEO names) onto it.

/// ASE class names, indexed by `sem_id`.
pub use egovox_proto::taxonomy::ASE_CLASSES;

/// Categories of other data sets (lower case) and the ASE class each is imported as.
///
/// ADT categories that have no counterpart (book, door, cup, figurine, ...) stay unmapped and
/// are imported with `class_id` -1 and their own name.
const SYNONYMS: &[(&str, &str)] = &[
    // AEO -> EFM (REFERENCE.md section 3).
    ("couch", "sofa"),
    ("wallart", "picture_frame"),
    ("wall art", "picture_frame"),
    ("plant", "flower_pot"),
    // ADT instance categories.
    ("dining chair", "chair"),
    ("armchair", "chair"),
    ("bar stool", "chair"),
    ("side table", "table"),
    ("coffee table", "table"),
    ("dining table", "table"),
    ("console table", "table"),
    ("wall artwork", "picture_frame"),
    ("picture", "picture_frame"),
    ("house plant", "flower_pot"),
    ("light", "lamp"),
    ("desk lamp", "lamp"),
    ("floor lamp", "lamp"),
    ("cabinets and shelves", "shelf"),
    ("bookcase", "shelf"),
    ("part of a cabinet/wardrobe", "cabinet"),
    ("wardrobe", "cabinet"),
    ("wall clock", "clock"),
    ("desk clock", "clock"),
    ("bed frame", "bed"),
    ("step ladder", "ladder"),
    ("dressing table", "dresser"),
    ("wall-mounted coat rack", "clothes_rack"),
    ("coat rack", "clothes_rack"),
    ("fork", "cutlery"),
    ("spoon", "cutlery"),
    ("knife", "cutlery"),
    ("television", "electronic_device"),
    ("laptop computer", "electronic_device"),
    ("consumer electronic device", "electronic_device"),
    ("rug", "floor_mat"),
    ("mat", "floor_mat"),
];

/// The `sem_id` of an ASE class name (exact, case-insensitive, spaces as underscores).
pub fn ase_class_id(name: &str) -> Option<i32> {
    let n = normalise(name);
    ASE_CLASSES.iter().position(|c| *c == n).map(|i| i as i32)
}

/// The ASE class (`sem_id`, name) a category of any data set maps to, when there is one.
pub fn map_category(category: &str) -> Option<(i32, &'static str)> {
    if let Some(id) = ase_class_id(category) {
        return Some((id, ASE_CLASSES[id as usize]));
    }
    let lower = category.trim().to_ascii_lowercase();
    let target = SYNONYMS.iter().find(|(k, _)| *k == lower)?.1;
    ase_class_id(target).map(|id| (id, ASE_CLASSES[id as usize]))
}

fn normalise(name: &str) -> String {
    name.trim().to_ascii_lowercase().replace([' ', '-'], "_")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taxonomy_ids_and_synonyms() {
        assert_eq!(ase_class_id("table"), Some(0));
        assert_eq!(ase_class_id("Window"), Some(28));
        assert_eq!(ase_class_id("picture frame"), Some(21));
        assert_eq!(map_category("Couch"), Some((1, "sofa")));
        assert_eq!(map_category("dining chair"), Some((3, "chair")));
        assert_eq!(map_category("house plant"), Some((13, "flower_pot")));
        assert_eq!(map_category("book"), None);
        for (_, target) in SYNONYMS {
            assert!(ase_class_id(target).is_some(), "{target}");
        }
    }
}
