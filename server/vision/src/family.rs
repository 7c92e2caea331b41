//! AprilTag families: names, the C library's family objects, and the tags' real bitmaps.

use std::collections::HashMap;
use std::fmt;
use std::str::FromStr;
use std::sync::{Arc, Mutex, OnceLock};

use apriltag_sys as sys;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum TagFamily {
    #[serde(rename = "tag16h5")]
    Tag16h5,
    #[serde(rename = "tag25h9")]
    Tag25h9,
    #[serde(rename = "tag36h11")]
    Tag36h11,
    #[serde(rename = "tagCircle21h7")]
    TagCircle21h7,
    #[serde(rename = "tagCircle49h12")]
    TagCircle49h12,
    #[serde(rename = "tagCustom48h12")]
    TagCustom48h12,
    #[serde(rename = "tagStandard41h12")]
    TagStandard41h12,
    #[serde(rename = "tagStandard52h13")]
    TagStandard52h13,
}

impl TagFamily {
    pub const ALL: [TagFamily; 8] = [
        TagFamily::Tag16h5,
        TagFamily::Tag25h9,
        TagFamily::Tag36h11,
        TagFamily::TagCircle21h7,
        TagFamily::TagCircle49h12,
        TagFamily::TagCustom48h12,
        TagFamily::TagStandard41h12,
        TagFamily::TagStandard52h13,
    ];

    /// The name the C library and its users know the family by.
    pub fn name(self) -> &'static str {
        match self {
            TagFamily::Tag16h5 => "tag16h5",
            TagFamily::Tag25h9 => "tag25h9",
            TagFamily::Tag36h11 => "tag36h11",
            TagFamily::TagCircle21h7 => "tagCircle21h7",
            TagFamily::TagCircle49h12 => "tagCircle49h12",
            TagFamily::TagCustom48h12 => "tagCustom48h12",
            TagFamily::TagStandard41h12 => "tagStandard41h12",
            TagFamily::TagStandard52h13 => "tagStandard52h13",
        }
    }

    fn info(self) -> &'static FamilyInfo {
        static INFO: OnceLock<Vec<FamilyInfo>> = OnceLock::new();
        let all = INFO.get_or_init(|| {
            TagFamily::ALL
                .iter()
                .map(|&f| FamilyInfo::read(&FamilyHandle::new(f)))
                .collect()
        });
        &all[TagFamily::ALL.iter().position(|&f| f == self).unwrap_or(0)]
    }

    /// How many distinct tags (ids) the family has.
    pub fn code_count(self) -> u32 {
        self.info().ncodes
    }

    /// Edge of the black square, in cells: tag size / this = one cell.
    pub fn width_at_border(self) -> u32 {
        self.info().width_at_border
    }

    /// Edge of the whole bitmap, in cells (quiet zone or outer data ring included).
    pub fn total_width(self) -> u32 {
        self.info().total_width
    }

    /// Whether the black square's edge has the white ring inside it and data bits outside (the
    /// tagStandard and tagCircle families) rather than a quiet zone outside it.
    pub fn reversed_border(self) -> bool {
        self.info().reversed_border
    }

    /// The tag's bitmap, made once per (family, id) and shared: the refinement needs it for every
    /// tag of every frame, and making it allocates a C family object.
    pub fn cached_bitmap(self, id: u32) -> Result<Arc<TagBitmap>, UnknownTag> {
        static CACHE: OnceLock<BitmapCache> = OnceLock::new();
        let cache = CACHE.get_or_init(Default::default);
        // A poisoned lock only means another thread panicked mid-insert of a finished value.
        if let Some(b) = cache
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&(self, id))
        {
            return Ok(b.clone());
        }
        let bitmap = Arc::new(self.bitmap(id)?);
        cache
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert((self, id), bitmap.clone());
        Ok(bitmap)
    }

    /// The tag's bitmap from the C library's own code tables (`apriltag_to_image`).
    pub fn bitmap(self, id: u32) -> Result<TagBitmap, UnknownTag> {
        let handle = FamilyHandle::new(self);
        // SAFETY: the handle owns a valid family for its lifetime.
        let ncodes = unsafe { (*handle.ptr).ncodes };
        if id >= ncodes {
            return Err(UnknownTag { family: self, id });
        }
        // SAFETY: id < ncodes as apriltag_to_image asserts; the returned image is ours to free.
        unsafe {
            let im = sys::apriltag_to_image(handle.ptr, id);
            let w = (*im).width as usize;
            let h = (*im).height as usize;
            let stride = (*im).stride as usize;
            let buf = std::slice::from_raw_parts((*im).buf, stride * h);
            let mut cells = Vec::with_capacity(w * h);
            for row in buf.chunks(stride).take(h) {
                cells.extend(row[..w].iter().map(|&v| v > 127));
            }
            sys::image_u8_destroy(im);
            Ok(TagBitmap { width: w, cells })
        }
    }
}

impl fmt::Display for TagFamily {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown tag family {given:?}; expected one of: {}", TagFamily::ALL.map(|f| f.name()).join(", "))]
pub struct UnknownFamily {
    pub given: String,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{family} has no tag with id {id}")]
pub struct UnknownTag {
    pub family: TagFamily,
    pub id: u32,
}

impl FromStr for TagFamily {
    type Err = UnknownFamily;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        TagFamily::ALL
            .into_iter()
            .find(|f| f.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| UnknownFamily { given: s.into() })
    }
}

type BitmapCache = Mutex<HashMap<(TagFamily, u32), Arc<TagBitmap>>>;

/// A tag's cells, row-major from the top-left as a camera in front of the tag sees it;
/// `true` is white.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TagBitmap {
    pub width: usize,
    pub cells: Vec<bool>,
}

impl TagBitmap {
    pub fn is_white(&self, col: usize, row: usize) -> bool {
        self.cells[row * self.width + col]
    }
}

struct FamilyInfo {
    ncodes: u32,
    reversed_border: bool,
    width_at_border: u32,
    total_width: u32,
}

impl FamilyInfo {
    fn read(handle: &FamilyHandle) -> Self {
        // SAFETY: the handle owns a valid family.
        let f = unsafe { &*handle.ptr };
        FamilyInfo {
            ncodes: f.ncodes,
            reversed_border: f.reversed_border,
            width_at_border: f.width_at_border as u32,
            total_width: f.total_width as u32,
        }
    }
}

/// Owns one C family object and frees it with the matching destroy function.
pub(crate) struct FamilyHandle {
    pub(crate) family: TagFamily,
    pub(crate) ptr: *mut sys::apriltag_family_t,
}

// SAFETY: the family object is plain data that the C library only reads after creation.
unsafe impl Send for FamilyHandle {}

impl FamilyHandle {
    pub(crate) fn new(family: TagFamily) -> Self {
        // SAFETY: the create functions allocate and fill a family; they take no input.
        let ptr = unsafe {
            match family {
                TagFamily::Tag16h5 => sys::tag16h5_create(),
                TagFamily::Tag25h9 => sys::tag25h9_create(),
                TagFamily::Tag36h11 => sys::tag36h11_create(),
                TagFamily::TagCircle21h7 => sys::tagCircle21h7_create(),
                TagFamily::TagCircle49h12 => sys::tagCircle49h12_create(),
                TagFamily::TagCustom48h12 => sys::tagCustom48h12_create(),
                TagFamily::TagStandard41h12 => sys::tagStandard41h12_create(),
                TagFamily::TagStandard52h13 => sys::tagStandard52h13_create(),
            }
        };
        assert!(
            !ptr.is_null(),
            "the AprilTag library could not allocate {family}"
        );
        FamilyHandle { family, ptr }
    }
}

impl Drop for FamilyHandle {
    fn drop(&mut self) {
        // SAFETY: ptr came from the matching create function and is freed once.
        unsafe {
            match self.family {
                TagFamily::Tag16h5 => sys::tag16h5_destroy(self.ptr),
                TagFamily::Tag25h9 => sys::tag25h9_destroy(self.ptr),
                TagFamily::Tag36h11 => sys::tag36h11_destroy(self.ptr),
                TagFamily::TagCircle21h7 => sys::tagCircle21h7_destroy(self.ptr),
                TagFamily::TagCircle49h12 => sys::tagCircle49h12_destroy(self.ptr),
                TagFamily::TagCustom48h12 => sys::tagCustom48h12_destroy(self.ptr),
                TagFamily::TagStandard41h12 => sys::tagStandard41h12_destroy(self.ptr),
                TagFamily::TagStandard52h13 => sys::tagStandard52h13_destroy(self.ptr),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn families_parse_by_name() {
        assert_eq!("tag36h11".parse::<TagFamily>(), Ok(TagFamily::Tag36h11));
        assert_eq!(
            "tagstandard41h12".parse::<TagFamily>(),
            Ok(TagFamily::TagStandard41h12)
        );
        let err = "tag99".parse::<TagFamily>().unwrap_err().to_string();
        assert!(err.contains("tag36h11"), "{err}");
    }

    #[test]
    fn family_geometry_comes_from_the_c_tables() {
        assert_eq!(TagFamily::Tag36h11.code_count(), 587);
        assert_eq!(TagFamily::Tag36h11.width_at_border(), 8);
        assert_eq!(TagFamily::Tag36h11.total_width(), 10);
        assert_eq!(TagFamily::TagStandard41h12.width_at_border(), 5);
        assert_eq!(TagFamily::TagStandard41h12.total_width(), 9);
    }

    #[test]
    fn tag36h11_bitmap_has_white_quiet_zone_and_black_border() {
        let b = TagFamily::Tag36h11.bitmap(0).unwrap();
        assert_eq!(b.width, 10);
        for i in 0..10 {
            assert!(b.is_white(i, 0) && b.is_white(i, 9) && b.is_white(0, i) && b.is_white(9, i));
        }
        for i in 1..9 {
            assert!(!b.is_white(i, 1) && !b.is_white(i, 8) && !b.is_white(1, i));
        }
        // Distinct ids have distinct payloads; the cache hands out the same bitmap.
        assert_ne!(b, TagFamily::Tag36h11.bitmap(1).unwrap());
        assert_eq!(*TagFamily::Tag36h11.cached_bitmap(0).unwrap(), b);
        assert!(TagFamily::Tag36h11.cached_bitmap(587).is_err());
        assert!(TagFamily::Tag36h11.bitmap(587).is_err());
    }
}
