//! The ASE object taxonomy (29 classes, REFERENCE.md section 3) and the classes the simulator builds.

/// ASE class names indexed by sem_id.
pub use egovox_proto::taxonomy::ASE_CLASSES as ASE_CLASS_NAMES;

/// The sem_id of an ASE class name, if it is one.
pub fn ase_sem_id(name: &str) -> Option<u8> {
    ASE_CLASS_NAMES
        .iter()
        .position(|&n| n == name)
        .and_then(|i| u8::try_from(i).ok())
}

/// Object classes the simulator builds (a subset of the ASE taxonomy).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ObjectClass {
    /// Table: top + legs.
    Table,
    /// Sofa: base + cushions + back + arms.
    Sofa,
    /// Shelf: carcass + shelves + books.
    Shelf,
    /// Chair: seat + 4 legs + back.
    Chair,
    /// Bed: frame + mattress + headboard + pillows.
    Bed,
    /// Flower pot: pot + soil + plant.
    FlowerPot,
    /// Floor lamp: base + pole + shade.
    Lamp,
    /// Cabinet: carcass + doors + handles.
    Cabinet,
    /// Picture frame on a wall: frame + canvas.
    PictureFrame,
    /// Mirror on a wall: frame + glass.
    Mirror,
    /// Dresser: carcass + drawers + handles + feet.
    Dresser,
    /// Window on an exterior wall: frame + panes + mullion.
    Window,
}

impl ObjectClass {
    /// Every class the simulator builds.
    pub const ALL: [ObjectClass; 12] = [
        ObjectClass::Table,
        ObjectClass::Sofa,
        ObjectClass::Shelf,
        ObjectClass::Chair,
        ObjectClass::Bed,
        ObjectClass::FlowerPot,
        ObjectClass::Lamp,
        ObjectClass::Cabinet,
        ObjectClass::PictureFrame,
        ObjectClass::Mirror,
        ObjectClass::Dresser,
        ObjectClass::Window,
    ];

    /// ASE class name.
    pub fn name(self) -> &'static str {
        match self {
            ObjectClass::Table => "table",
            ObjectClass::Sofa => "sofa",
            ObjectClass::Shelf => "shelf",
            ObjectClass::Chair => "chair",
            ObjectClass::Bed => "bed",
            ObjectClass::FlowerPot => "flower_pot",
            ObjectClass::Lamp => "lamp",
            ObjectClass::Cabinet => "cabinet",
            ObjectClass::PictureFrame => "picture_frame",
            ObjectClass::Mirror => "mirror",
            ObjectClass::Dresser => "dresser",
            ObjectClass::Window => "window",
        }
    }

    /// ASE sem_id (index into [`ASE_CLASS_NAMES`]).
    pub fn sem_id(self) -> u8 {
        match self {
            ObjectClass::Table => 0,
            ObjectClass::Sofa => 1,
            ObjectClass::Shelf => 2,
            ObjectClass::Chair => 3,
            ObjectClass::Bed => 4,
            ObjectClass::FlowerPot => 13,
            ObjectClass::Lamp => 16,
            ObjectClass::Cabinet => 19,
            ObjectClass::PictureFrame => 21,
            ObjectClass::Mirror => 22,
            ObjectClass::Dresser => 24,
            ObjectClass::Window => 28,
        }
    }

    /// Whether the object hangs on a wall (picture frame, mirror, window) instead of standing.
    pub fn hangs_on_wall(self) -> bool {
        matches!(
            self,
            ObjectClass::PictureFrame | ObjectClass::Mirror | ObjectClass::Window
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sem_ids_match_the_ase_table() {
        for c in ObjectClass::ALL {
            assert_eq!(ase_sem_id(c.name()), Some(c.sem_id()), "{}", c.name());
        }
        assert_eq!(ase_sem_id("window"), Some(28));
        assert_eq!(ase_sem_id("wall"), None);
    }
}
