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

/// ATEK's category names and the EFM class each becomes: efm3d's
/// `config/taxonomy/atek_to_efm.csv` (ATEK name, EFM name; the EFM id is the name's `sem_id`).
/// ATEK's `other` is not a class: efm3d drops those boxes.
pub const ATEK_TO_EFM: &[(&str, &str)] = &[
    ("table", "table"),
    ("sofa", "sofa"),
    ("shelves", "shelf"),
    ("chair", "chair"),
    ("bed", "bed"),
    ("floor mat", "floor_mat"),
    ("exercise_weight", "exercise_weight"),
    ("cutlery", "cutlery"),
    ("container", "container"),
    ("clock", "clock"),
    ("cart", "cart"),
    ("vase", "vase"),
    ("tent", "tent"),
    ("plant", "flower_pot"),
    ("pillow", "pillow"),
    ("mount", "mount"),
    ("lamp", "lamp"),
    ("ladder", "ladder"),
    ("fan", "fan"),
    ("cabinet", "cabinet"),
    ("jar", "jar"),
    ("picture", "picture_frame"),
    ("mirror", "mirror"),
    ("electronic_device", "electronic_device"),
    ("dresser", "dresser"),
    ("clothes_rack", "clothes_rack"),
    ("battery_charger", "battery_charger"),
    ("air_conditioner", "air_conditioner"),
    ("window", "window"),
];

/// AEO's category names and the EFM class each becomes: efm3d's
/// `config/taxonomy/aeo_to_efm.csv` (AEO name, EFM name; the EFM id is the name's `sem_id`).
/// efm3d keeps only the objects whose prototype is one of these names.
pub const AEO_TO_EFM: &[(&str, &str)] = &[
    ("Chair", "chair"),
    ("Couch", "sofa"),
    ("Table", "table"),
    ("Bed", "bed"),
    ("WallArt", "picture_frame"),
    ("Plant", "flower_pot"),
    ("Window", "window"),
    ("Mirror", "mirror"),
    ("Lamp", "lamp"),
];

/// The EFM class (`sem_id`, name) of an AEO prototype name with [`AEO_TO_EFM`] (exact names,
/// as efm3d looks them up); None for a name outside the mapping.
pub fn map_aeo_category(name: &str) -> Option<(i32, &'static str)> {
    let (_, efm) = AEO_TO_EFM.iter().find(|(a, _)| *a == name)?;
    ase_class_id(efm).map(|id| (id, ASE_CLASSES[id as usize]))
}

/// What an ATEK category name becomes in the EFM taxonomy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AtekClass {
    /// An EFM class: `sem_id` and name.
    Efm(i32, &'static str),
    /// ATEK's `other`: not an object class, left out as efm3d does.
    Other,
    /// A name outside efm3d's mapping.
    Unknown,
}

/// Maps an ATEK category name with [`ATEK_TO_EFM`] (exact names, as efm3d looks them up).
pub fn map_atek_category(name: &str) -> AtekClass {
    if name == "other" {
        return AtekClass::Other;
    }
    match ATEK_TO_EFM.iter().find(|(a, _)| *a == name) {
        Some((_, efm)) => match ase_class_id(efm) {
            Some(id) => AtekClass::Efm(id, ASE_CLASSES[id as usize]),
            None => AtekClass::Unknown,
        },
        None => AtekClass::Unknown,
    }
}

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

    /// efm3d's aeo_to_efm.csv gives the ids chair 3, sofa 1, table 0, bed 4, picture_frame 21,
    /// flower_pot 13, window 28, mirror 22, lamp 16; the names resolve to exactly those.
    #[test]
    fn aeo_names_map_to_efm3d_ids() {
        let ids: Vec<i32> = AEO_TO_EFM
            .iter()
            .map(|(a, _)| map_aeo_category(a).expect("mapped").0)
            .collect();
        assert_eq!(ids, [3, 1, 0, 4, 21, 13, 28, 22, 16]);
        assert_eq!(map_aeo_category("chair"), None, "exact names, as efm3d");
        assert_eq!(map_aeo_category("Book"), None);
    }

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
        // efm3d's ATEK mapping covers the 29 classes once each, ids in table order.
        assert_eq!(ATEK_TO_EFM.len(), ASE_CLASSES.len());
        for (i, (atek, _)) in ATEK_TO_EFM.iter().enumerate() {
            assert_eq!(
                map_atek_category(atek),
                AtekClass::Efm(i as i32, ASE_CLASSES[i])
            );
        }
        assert_eq!(map_atek_category("other"), AtekClass::Other);
        assert_eq!(map_atek_category("book"), AtekClass::Unknown);
    }
}
