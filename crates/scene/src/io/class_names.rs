//! The naming rule that turns a file's node, mesh, object or material
//! names into mpcat40 classes ([`class_from_name`]), with the synonym table
//! for common names that are not mpcat40 spellings.

use mast_msgs::mpcat40::{self, ClassId, NUM_CLASSES, UNLABELED};

/// Common names for things that are not mpcat40 spellings, after
/// normalisation (see [`class_from_name`]).
const SYNONYMS: &[(&str, &str)] = &[
    ("tv", "tv_monitor"),
    ("television", "tv_monitor"),
    ("monitor", "tv_monitor"),
    ("computer_monitor", "tv_monitor"),
    ("screen", "tv_monitor"),
    ("couch", "sofa"),
    ("settee", "sofa"),
    ("loveseat", "sofa"),
    ("armchair", "chair"),
    ("office_chair", "chair"),
    ("lamp", "lighting"),
    ("light", "lighting"),
    ("chandelier", "lighting"),
    ("fridge", "appliances"),
    ("refrigerator", "appliances"),
    ("oven", "appliances"),
    ("stove", "appliances"),
    ("cooker", "appliances"),
    ("microwave", "appliances"),
    ("dishwasher", "appliances"),
    ("washing_machine", "appliances"),
    ("washer", "appliances"),
    ("dryer", "appliances"),
    ("appliance", "appliances"),
    ("desk", "table"),
    ("coffee_table", "table"),
    ("dining_table", "table"),
    ("side_table", "table"),
    ("drawers", "chest_of_drawers"),
    ("dresser", "chest_of_drawers"),
    ("nightstand", "chest_of_drawers"),
    ("night_stand", "chest_of_drawers"),
    ("rug", "floor"),
    ("carpet", "floor"),
    ("ground", "floor"),
    ("bookshelf", "shelving"),
    ("bookcase", "shelving"),
    ("shelf", "shelving"),
    ("shelves", "shelving"),
    ("painting", "picture"),
    ("poster", "picture"),
    ("picture_frame", "picture"),
    ("pillow", "cushion"),
    ("bath", "bathtub"),
    ("tub", "bathtub"),
    ("potted_plant", "plant"),
    ("houseplant", "plant"),
    ("flower", "plant"),
    ("drape", "curtain"),
    ("drapes", "curtain"),
    ("stair", "stairs"),
    ("staircase", "stairs"),
    ("steps", "stairs"),
    ("wc", "toilet"),
    ("basin", "sink"),
    ("washbasin", "sink"),
    ("countertop", "counter"),
    ("worktop", "counter"),
    ("cupboard", "cabinet"),
    ("wardrobe", "cabinet"),
    ("pillar", "column"),
    ("handrail", "railing"),
    ("banister", "railing"),
    ("blind", "blinds"),
    ("whiteboard", "board_panel"),
    ("blackboard", "board_panel"),
    ("bench", "seating"),
    ("treadmill", "gym_equipment"),
    ("clothing", "clothes"),
    ("door_frame", "door"),
    ("doorframe", "door"),
];

/// The class a node / mesh / object / material name maps to.
///
/// The rule, in order:
/// 1. lower-case and trim; cut at the first `.`, `#` or `:` (Blender's
///    `Chair.001`, `wall#2`, `table:top`);
/// 2. spaces and `-` become `_`, runs of `_` collapse, `_` at either end go;
/// 3. a bare number `5`, or `class_5` / `mpcat40_5`, is class id 5 (ids
///    outside the table give `None`);
/// 4. trailing digits and `_` are cut (`chair_3`, `chair3` → `chair`);
/// 5. exact mpcat40 name (`void` and `unlabeled` included), then the synonym
///    table (`tv` → `tv_monitor`, `couch` → `sofa`, `lamp` → `lighting`,
///    `fridge`/`oven` → `appliances`, `desk` → `table`, `drawers` →
///    `chest_of_drawers`, `rug`/`carpet` → `floor`, …), then the same two
///    with one trailing `s` removed (`chairs`, `walls`).
///
/// Anything else (including the empty name) is `None`; loaders then try the
/// next name and finally use `UNLABELED`.
pub fn class_from_name(name: &str) -> Option<ClassId> {
    let lower = name.trim().to_lowercase();
    let cut = lower.split(['.', '#', ':']).next().unwrap_or("");
    let mut norm = String::with_capacity(cut.len());
    for ch in cut.chars() {
        let ch = if ch == ' ' || ch == '-' || ch == '\t' {
            '_'
        } else {
            ch
        };
        if ch == '_' && (norm.is_empty() || norm.ends_with('_')) {
            continue;
        }
        norm.push(ch);
    }
    let norm = norm.trim_end_matches('_');
    if norm.is_empty() {
        return None;
    }

    let numeric = norm
        .strip_prefix("mpcat40_")
        .or_else(|| norm.strip_prefix("class_"))
        .unwrap_or(norm);
    if !numeric.is_empty() && numeric.bytes().all(|b| b.is_ascii_digit()) {
        return numeric
            .parse::<usize>()
            .ok()
            .filter(|&id| id < NUM_CLASSES)
            .map(|id| id as ClassId);
    }

    let base = norm.trim_end_matches(|c: char| c.is_ascii_digit() || c == '_');
    if base.is_empty() {
        return None;
    }
    let lookup = |s: &str| {
        mpcat40::class_by_name(s).or_else(|| {
            SYNONYMS
                .iter()
                .find(|(k, _)| *k == s)
                .and_then(|(_, v)| mpcat40::class_by_name(v))
        })
    };
    lookup(base).or_else(|| base.strip_suffix('s').and_then(lookup))
}

/// The first name of `names` that maps to a class, else `UNLABELED`.
pub(super) fn class_of_names(names: &[String]) -> ClassId {
    names
        .iter()
        .find_map(|n| class_from_name(n))
        .unwrap_or(UNLABELED)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mast_msgs::mpcat40::{CHAIR, CHEST_OF_DRAWERS, SOFA, TABLE, TV_MONITOR, WALL};

    #[test]
    fn class_names_follow_the_rule() {
        assert_eq!(class_from_name("chair"), Some(CHAIR));
        assert_eq!(class_from_name("Chair.001"), Some(CHAIR));
        assert_eq!(class_from_name("chair_3"), Some(CHAIR));
        assert_eq!(class_from_name("tv_monitor"), Some(TV_MONITOR));
        assert_eq!(class_from_name("TV Monitor"), Some(TV_MONITOR));
        assert_eq!(class_from_name("chest-of-drawers"), Some(CHEST_OF_DRAWERS));
        assert_eq!(class_from_name("couch"), Some(SOFA));
        assert_eq!(class_from_name("mpcat40_5"), Some(TABLE));
        assert_eq!(class_from_name("class_5"), Some(TABLE));
        assert_eq!(class_from_name("5"), Some(TABLE));
        assert_eq!(class_from_name("banana"), None);
        assert_eq!(class_from_name(""), None);
        assert_eq!(class_from_name(".001"), None);
        assert_eq!(class_from_name("class_42"), None);
        assert_eq!(class_from_name("Chairs"), Some(CHAIR));
        assert_eq!(class_from_name("wall#2"), Some(WALL));
        assert_eq!(class_from_name("  Wall-3 "), Some(WALL));
        assert_eq!(class_from_name("unlabeled"), Some(UNLABELED));
        // Every export name maps back to its class.
        for c in mpcat40::CLASSES {
            assert_eq!(class_from_name(c.name), Some(c.id), "{}", c.name);
            assert_eq!(class_from_name(&format!("{}.007", c.name)), Some(c.id));
        }
        // Every synonym points at a real class.
        for (k, v) in SYNONYMS {
            assert!(mpcat40::class_by_name(v).is_some(), "{k} -> {v}");
            assert_eq!(class_from_name(k), mpcat40::class_by_name(v), "{k}");
        }
    }
}
