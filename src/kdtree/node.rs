//! The 8-byte kd-tree node.

use crate::geometry::Axis;

/// One node of the kd-tree, exactly 8 bytes.
///
/// Layout (as in pbrt-v3): a 32-bit payload and a 32-bit `flags` word. The two low bits of
/// `flags` hold the split axis (0, 1, 2) or 3 for a leaf; the upper 30 bits hold the index of
/// the right child (internal node) or the number of triangles (leaf). The payload is the split
/// position (f32 bits) of an internal node, or the index of a leaf's first entry in the tree's
/// primitive-index list.
///
/// Nodes are stored depth first, so the left child of node `i` is always node `i + 1`.
///
/// ```
/// use kdray::kdtree::Node;
/// let inner = Node::internal(1, 0.5, 7);
/// assert_eq!((inner.axis(), inner.split(), inner.right_child()), (1, 0.5, 7));
/// let leaf = Node::leaf(62, 20);
/// assert!(leaf.is_leaf());
/// assert_eq!(leaf.triangle_range(), 62..82);
/// ```
#[derive(Clone, Copy, PartialEq, Eq)]
#[repr(C)]
pub struct Node {
    payload: u32,
    flags: u32,
}

const _: () = assert!(std::mem::size_of::<Node>() == 8);

const LEAF_TAG: u32 = 3;

impl Node {
    /// Largest right-child index or leaf count a node can hold (30 bits).
    pub const MAX_INDEX: u32 = (1 << 30) - 1;

    /// An internal node splitting at `axis = split`, whose right child is node `right`.
    #[inline]
    pub fn internal(axis: Axis, split: f32, right: u32) -> Node {
        assert!(axis < 3 && right <= Self::MAX_INDEX, "kd-tree too large for 30-bit child indices");
        Node { payload: split.to_bits(), flags: (right << 2) | axis as u32 }
    }

    /// A leaf referencing entries `first..first + count` of the primitive-index list.
    #[inline]
    pub fn leaf(first: u32, count: u32) -> Node {
        assert!(count <= Self::MAX_INDEX, "kd-tree leaf too large for a 30-bit count");
        Node { payload: first, flags: (count << 2) | LEAF_TAG }
    }

    /// True for a leaf.
    #[inline(always)]
    pub fn is_leaf(&self) -> bool {
        self.flags & 3 == LEAF_TAG
    }

    /// Split axis of an internal node.
    #[inline(always)]
    pub fn axis(&self) -> Axis {
        (self.flags & 3) as Axis
    }

    /// Split position of an internal node.
    #[inline(always)]
    pub fn split(&self) -> f32 {
        f32::from_bits(self.payload)
    }

    /// Index of the right child of an internal node (the left child is the next node).
    #[inline(always)]
    pub fn right_child(&self) -> u32 {
        self.flags >> 2
    }

    /// Index of a leaf's first entry in the primitive-index list.
    #[inline(always)]
    pub fn first(&self) -> u32 {
        self.payload
    }

    /// Number of triangles referenced by a leaf.
    #[inline(always)]
    pub fn count(&self) -> u32 {
        self.flags >> 2
    }

    /// The leaf's entries in the primitive-index list.
    #[inline(always)]
    pub fn triangle_range(&self) -> std::ops::Range<usize> {
        self.first() as usize..(self.first() + self.count()) as usize
    }
}

impl std::fmt::Debug for Node {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.is_leaf() {
            write!(f, "Leaf {{ first: {}, count: {} }}", self.first(), self.count())
        } else {
            write!(f, "Internal {{ axis: {}, split: {}, right: {} }}", self.axis(), self.split(), self.right_child())
        }
    }
}
