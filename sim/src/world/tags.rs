//! What each collider is, stored in rapier's `user_data`, so contact pairs can be classified
//! (robot vs fixture vs object) without lookups on the hot path.

use rapier3d::prelude::{ColliderHandle, ColliderSet};

/// The role of a collider in the latch-box world.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Tag {
    /// Untagged.
    None = 0,
    /// An arm link or finger body.
    Robot = 1,
    /// The left (leading) fingertip pad.
    PadLeft = 2,
    /// The right (following) fingertip pad.
    PadRight = 3,
    /// The table top.
    Table = 10,
    /// The cup holder ring.
    CupHolder = 11,
    /// The egg's start nest.
    EggNest = 12,
    /// The egg holder ring.
    EggHolder = 13,
    /// The latch hinge post.
    LatchPost = 14,
    /// The coffee cup.
    Cup = 20,
    /// The egg.
    Egg = 21,
    /// The latch arm and handle.
    Latch = 22,
}

impl Tag {
    /// Decodes a collider's `user_data`.
    pub fn of(colliders: &ColliderSet, h: ColliderHandle) -> Tag {
        match colliders.get(h).map(|c| c.user_data as u8) {
            Some(1) => Tag::Robot,
            Some(2) => Tag::PadLeft,
            Some(3) => Tag::PadRight,
            Some(10) => Tag::Table,
            Some(11) => Tag::CupHolder,
            Some(12) => Tag::EggNest,
            Some(13) => Tag::EggHolder,
            Some(14) => Tag::LatchPost,
            Some(20) => Tag::Cup,
            Some(21) => Tag::Egg,
            Some(22) => Tag::Latch,
            _ => Tag::None,
        }
    }

    /// True for any part of the robot (links, fingers, pads).
    pub fn is_robot(self) -> bool {
        matches!(self, Tag::Robot | Tag::PadLeft | Tag::PadRight)
    }

    /// True for fixed parts of the world.
    pub fn is_fixture(self) -> bool {
        matches!(
            self,
            Tag::Table | Tag::CupHolder | Tag::EggNest | Tag::EggHolder | Tag::LatchPost
        )
    }

    /// The value stored in `user_data`.
    pub fn bits(self) -> u128 {
        self as u8 as u128
    }
}
