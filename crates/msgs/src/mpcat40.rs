//! The 40 Matterport3D object categories (mpcat40), the class ids used in every
//! message, image and map of the system.
//!
//! Index 0 is `void` (no surface), 1–40 are the categories, 41 is `unlabeled`.
//! The table is Matterport3D's own (`data/mpcat40.tsv`, checked by a test); the
//! colours are the usual display colours, not the simulator's surface albedo.

/// A class id: an index into [`CLASSES`].
pub type ClassId = u8;

/// One row of the mpcat40 table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClassInfo {
    /// The class id (row index).
    pub id: ClassId,
    /// Matterport3D's name, lower case with underscores.
    pub name: &'static str,
    /// Display colour (sRGB).
    pub color: [u8; 3],
}

/// Number of rows in the table, `void` and `unlabeled` included.
pub const NUM_CLASSES: usize = 42;

/// `void`
pub const VOID: ClassId = 0;
/// `wall`
pub const WALL: ClassId = 1;
/// `floor`
pub const FLOOR: ClassId = 2;
/// `chair`
pub const CHAIR: ClassId = 3;
/// `door`
pub const DOOR: ClassId = 4;
/// `table`
pub const TABLE: ClassId = 5;
/// `picture`
pub const PICTURE: ClassId = 6;
/// `cabinet`
pub const CABINET: ClassId = 7;
/// `cushion`
pub const CUSHION: ClassId = 8;
/// `window`
pub const WINDOW: ClassId = 9;
/// `sofa`
pub const SOFA: ClassId = 10;
/// `bed`
pub const BED: ClassId = 11;
/// `curtain`
pub const CURTAIN: ClassId = 12;
/// `chest_of_drawers`
pub const CHEST_OF_DRAWERS: ClassId = 13;
/// `plant`
pub const PLANT: ClassId = 14;
/// `sink`
pub const SINK: ClassId = 15;
/// `stairs`
pub const STAIRS: ClassId = 16;
/// `ceiling`
pub const CEILING: ClassId = 17;
/// `toilet`
pub const TOILET: ClassId = 18;
/// `stool`
pub const STOOL: ClassId = 19;
/// `towel`
pub const TOWEL: ClassId = 20;
/// `mirror`
pub const MIRROR: ClassId = 21;
/// `tv_monitor`
pub const TV_MONITOR: ClassId = 22;
/// `shower`
pub const SHOWER: ClassId = 23;
/// `column`
pub const COLUMN: ClassId = 24;
/// `bathtub`
pub const BATHTUB: ClassId = 25;
/// `counter`
pub const COUNTER: ClassId = 26;
/// `fireplace`
pub const FIREPLACE: ClassId = 27;
/// `lighting`
pub const LIGHTING: ClassId = 28;
/// `beam`
pub const BEAM: ClassId = 29;
/// `railing`
pub const RAILING: ClassId = 30;
/// `shelving`
pub const SHELVING: ClassId = 31;
/// `blinds`
pub const BLINDS: ClassId = 32;
/// `gym_equipment`
pub const GYM_EQUIPMENT: ClassId = 33;
/// `seating`
pub const SEATING: ClassId = 34;
/// `board_panel`
pub const BOARD_PANEL: ClassId = 35;
/// `furniture`
pub const FURNITURE: ClassId = 36;
/// `appliances`
pub const APPLIANCES: ClassId = 37;
/// `clothes`
pub const CLOTHES: ClassId = 38;
/// `objects`
pub const OBJECTS: ClassId = 39;
/// `misc`
pub const MISC: ClassId = 40;
/// `unlabeled`
pub const UNLABELED: ClassId = 41;

/// The whole table, indexed by class id.
pub const CLASSES: [ClassInfo; NUM_CLASSES] = [
    ClassInfo {
        id: 0,
        name: "void",
        color: [255, 255, 255],
    },
    ClassInfo {
        id: 1,
        name: "wall",
        color: [174, 199, 232],
    },
    ClassInfo {
        id: 2,
        name: "floor",
        color: [112, 128, 144],
    },
    ClassInfo {
        id: 3,
        name: "chair",
        color: [152, 223, 138],
    },
    ClassInfo {
        id: 4,
        name: "door",
        color: [197, 176, 213],
    },
    ClassInfo {
        id: 5,
        name: "table",
        color: [255, 127, 14],
    },
    ClassInfo {
        id: 6,
        name: "picture",
        color: [214, 39, 40],
    },
    ClassInfo {
        id: 7,
        name: "cabinet",
        color: [31, 119, 180],
    },
    ClassInfo {
        id: 8,
        name: "cushion",
        color: [188, 189, 34],
    },
    ClassInfo {
        id: 9,
        name: "window",
        color: [255, 152, 150],
    },
    ClassInfo {
        id: 10,
        name: "sofa",
        color: [44, 160, 44],
    },
    ClassInfo {
        id: 11,
        name: "bed",
        color: [227, 119, 194],
    },
    ClassInfo {
        id: 12,
        name: "curtain",
        color: [222, 158, 214],
    },
    ClassInfo {
        id: 13,
        name: "chest_of_drawers",
        color: [148, 103, 189],
    },
    ClassInfo {
        id: 14,
        name: "plant",
        color: [140, 162, 82],
    },
    ClassInfo {
        id: 15,
        name: "sink",
        color: [132, 60, 57],
    },
    ClassInfo {
        id: 16,
        name: "stairs",
        color: [158, 218, 229],
    },
    ClassInfo {
        id: 17,
        name: "ceiling",
        color: [156, 158, 222],
    },
    ClassInfo {
        id: 18,
        name: "toilet",
        color: [231, 150, 156],
    },
    ClassInfo {
        id: 19,
        name: "stool",
        color: [99, 121, 57],
    },
    ClassInfo {
        id: 20,
        name: "towel",
        color: [140, 86, 75],
    },
    ClassInfo {
        id: 21,
        name: "mirror",
        color: [219, 219, 141],
    },
    ClassInfo {
        id: 22,
        name: "tv_monitor",
        color: [214, 97, 107],
    },
    ClassInfo {
        id: 23,
        name: "shower",
        color: [206, 219, 156],
    },
    ClassInfo {
        id: 24,
        name: "column",
        color: [231, 186, 82],
    },
    ClassInfo {
        id: 25,
        name: "bathtub",
        color: [57, 59, 121],
    },
    ClassInfo {
        id: 26,
        name: "counter",
        color: [165, 81, 148],
    },
    ClassInfo {
        id: 27,
        name: "fireplace",
        color: [173, 73, 74],
    },
    ClassInfo {
        id: 28,
        name: "lighting",
        color: [181, 207, 107],
    },
    ClassInfo {
        id: 29,
        name: "beam",
        color: [82, 84, 163],
    },
    ClassInfo {
        id: 30,
        name: "railing",
        color: [189, 158, 57],
    },
    ClassInfo {
        id: 31,
        name: "shelving",
        color: [196, 156, 148],
    },
    ClassInfo {
        id: 32,
        name: "blinds",
        color: [247, 182, 210],
    },
    ClassInfo {
        id: 33,
        name: "gym_equipment",
        color: [107, 110, 207],
    },
    ClassInfo {
        id: 34,
        name: "seating",
        color: [255, 187, 120],
    },
    ClassInfo {
        id: 35,
        name: "board_panel",
        color: [199, 199, 199],
    },
    ClassInfo {
        id: 36,
        name: "furniture",
        color: [140, 109, 49],
    },
    ClassInfo {
        id: 37,
        name: "appliances",
        color: [231, 203, 148],
    },
    ClassInfo {
        id: 38,
        name: "clothes",
        color: [206, 109, 189],
    },
    ClassInfo {
        id: 39,
        name: "objects",
        color: [23, 190, 207],
    },
    ClassInfo {
        id: 40,
        name: "misc",
        color: [127, 127, 127],
    },
    ClassInfo {
        id: 41,
        name: "unlabeled",
        color: [0, 0, 0],
    },
];

/// The class called `name` (exact mpcat40 spelling), if any.
pub fn class_by_name(name: &str) -> Option<ClassId> {
    CLASSES.iter().find(|c| c.name == name).map(|c| c.id)
}

/// The name of class `id`, or `None` when `id` is outside the table.
pub fn class_name(id: ClassId) -> Option<&'static str> {
    CLASSES.get(id as usize).map(|c| c.name)
}

/// Whether `id` is a valid class id.
pub fn is_valid_class(id: ClassId) -> bool {
    (id as usize) < NUM_CLASSES
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_matches_matterport_tsv() {
        let tsv = include_str!("../data/mpcat40.tsv");
        let mut rows = 0;
        for (i, line) in tsv.lines().skip(1).enumerate() {
            let cols: Vec<&str> = line.split('\t').collect();
            let info = CLASSES[i];
            assert_eq!(cols[0].parse::<usize>().unwrap(), info.id as usize);
            assert_eq!(cols[1], info.name);
            let hex = format!(
                "#{:02x}{:02x}{:02x}",
                info.color[0], info.color[1], info.color[2]
            );
            assert_eq!(cols[2], hex);
            rows += 1;
        }
        assert_eq!(rows, NUM_CLASSES);
    }

    #[test]
    fn lookups() {
        assert_eq!(class_by_name("chair"), Some(CHAIR));
        assert_eq!(class_by_name("Chair"), None);
        assert_eq!(class_name(DOOR), Some("door"));
        assert_eq!(class_name(200), None);
        assert!(is_valid_class(UNLABELED));
        assert!(!is_valid_class(42));
    }
}
