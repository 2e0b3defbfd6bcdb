//! The SIMD lanes a packet runs in: four in glam's [`Vec4`] (SSE on x86-64, which every
//! processor of the architecture has), and sixteen in an AVX-512 register for the batch loops'
//! AVX-512 copy (see `isa.rs`), where one node step then serves sixteen coherent rays. The
//! leaf test (`leaf.rs`) runs in them too, one triangle per lane, and single rays' leaf test
//! in the AVX-512 copy in eight lanes of a 256-bit register.
//!
//! Every type gives each lane the IEEE operation the single-ray path performs on its own
//! numbers (no fused multiply-add, the same minimum and maximum on NaN), so that a packet or a
//! leaf block of any width answers bit for bit like single rays and single triangles.

use glam::{BVec4A, Vec4};
use std::ops::{Add, BitAnd, BitAndAssign, BitOr, BitOrAssign, Div, Mul, Not, Sub};

/// `N` floats operated on lane by lane.
pub(super) trait Lanes<const N: usize>:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self>
{
    /// One flag per lane, as comparisons give them.
    type Mask: LaneMask;

    fn splat(x: f32) -> Self;
    fn from_array(values: [f32; N]) -> Self;
    fn to_array(self) -> [f32; N];
    fn abs(self) -> Self;
    /// Lane by lane `if self < other { self } else { other }`, as SSE's `minps` (so `other`
    /// when either is NaN).
    fn min(self, other: Self) -> Self;
    /// Lane by lane `if self > other { self } else { other }`, as SSE's `maxps`.
    fn max(self, other: Self) -> Self;
    /// `if mask { a } else { b }` lane by lane.
    fn select(mask: Self::Mask, a: Self, b: Self) -> Self;
    fn cmplt(self, other: Self) -> Self::Mask;
    fn cmple(self, other: Self) -> Self::Mask;
    fn cmpgt(self, other: Self) -> Self::Mask;
    fn cmpge(self, other: Self) -> Self::Mask;
    fn cmpeq(self, other: Self) -> Self::Mask;
    /// Not equal, true when either lane is NaN.
    fn cmpne(self, other: Self) -> Self::Mask;

    /// Every lane holds lane 0's value.
    #[inline(always)]
    fn splat_first(self) -> Self {
        Self::splat(self.to_array()[0])
    }

    /// Lanes `0..count` set (all of them when `count >= N`).
    fn lanes_below(count: usize) -> Self::Mask;

    /// The floats at `values` in the lanes of `mask`, zero in the others.
    ///
    /// # Safety
    /// `values` must point at `N` readable floats (the load may read all of them; only those
    /// of `mask` are kept).
    unsafe fn load_masked(values: *const f32, mask: Self::Mask) -> Self;

    /// `self` with lane `lane` set to `x`.
    #[inline(always)]
    fn with_lane(self, lane: usize, x: f32) -> Self {
        let mut values = self.to_array();
        values[lane] = x;
        Self::from_array(values)
    }
}

/// Flags per lane, with bit `i` of [`LaneMask::bits`] standing for lane `i`.
pub(super) trait LaneMask:
    Copy + BitAnd<Output = Self> + BitOr<Output = Self> + Not<Output = Self> + BitAndAssign + BitOrAssign
{
    const NONE: Self;
    const ALL: Self;
    fn bits(self) -> u32;
    fn from_bits(bits: u32) -> Self;

    #[inline(always)]
    fn any(self) -> bool {
        self.bits() != 0
    }

    #[inline(always)]
    fn all(self) -> bool {
        self.bits() == Self::ALL.bits()
    }

    /// The indices of the set lanes, lowest first.
    #[inline(always)]
    fn set_lanes(self) -> impl Iterator<Item = usize> {
        set_bits(self.bits())
    }
}

/// The indices of the set bits of `bits`, lowest first.
#[inline(always)]
pub(super) fn set_bits(mut bits: u32) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        (bits != 0).then(|| {
            let lane = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            lane
        })
    })
}

impl Lanes<4> for Vec4 {
    type Mask = BVec4A;

    #[inline(always)]
    fn splat(x: f32) -> Vec4 {
        Vec4::splat(x)
    }
    #[inline(always)]
    fn from_array(values: [f32; 4]) -> Vec4 {
        Vec4::from_array(values)
    }
    #[inline(always)]
    fn to_array(self) -> [f32; 4] {
        Vec4::to_array(&self)
    }
    #[inline(always)]
    fn abs(self) -> Vec4 {
        Vec4::abs(self)
    }
    #[inline(always)]
    fn min(self, other: Vec4) -> Vec4 {
        Vec4::min(self, other)
    }
    #[inline(always)]
    fn max(self, other: Vec4) -> Vec4 {
        Vec4::max(self, other)
    }
    #[inline(always)]
    fn select(mask: BVec4A, a: Vec4, b: Vec4) -> Vec4 {
        Vec4::select(mask, a, b)
    }
    #[inline(always)]
    fn cmplt(self, other: Vec4) -> BVec4A {
        Vec4::cmplt(self, other)
    }
    #[inline(always)]
    fn cmple(self, other: Vec4) -> BVec4A {
        Vec4::cmple(self, other)
    }
    #[inline(always)]
    fn cmpgt(self, other: Vec4) -> BVec4A {
        Vec4::cmpgt(self, other)
    }
    #[inline(always)]
    fn cmpge(self, other: Vec4) -> BVec4A {
        Vec4::cmpge(self, other)
    }
    #[inline(always)]
    fn cmpeq(self, other: Vec4) -> BVec4A {
        Vec4::cmpeq(self, other)
    }
    #[inline(always)]
    fn cmpne(self, other: Vec4) -> BVec4A {
        Vec4::cmpne(self, other)
    }
    #[inline(always)]
    fn lanes_below(count: usize) -> BVec4A {
        // One comparison, where `BVec4A::new` from four flags is a dozen instructions in SSE2.
        Vec4::new(0.0, 1.0, 2.0, 3.0).cmplt(Vec4::splat(count.min(4) as f32))
    }
    #[inline(always)]
    unsafe fn load_masked(values: *const f32, mask: BVec4A) -> Vec4 {
        // SAFETY: the caller guarantees four readable floats; the loads need no alignment.
        #[cfg(target_arch = "x86_64")]
        let all = Vec4::from(unsafe { std::arch::x86_64::_mm_loadu_ps(values) });
        #[cfg(not(target_arch = "x86_64"))]
        let all = Vec4::from_array(unsafe { values.cast::<[f32; 4]>().read_unaligned() });
        // An AND with the mask, so that what lies beyond the row (another row's values,
        // possibly mesh indices read as subnormal floats) never reaches the arithmetic.
        Vec4::select(mask, all, Vec4::ZERO)
    }
}

impl LaneMask for BVec4A {
    const NONE: BVec4A = BVec4A::FALSE;
    const ALL: BVec4A = BVec4A::TRUE;

    #[inline(always)]
    fn bits(self) -> u32 {
        self.bitmask()
    }
    #[inline(always)]
    fn from_bits(bits: u32) -> BVec4A {
        BVec4A::new(bits & 1 != 0, bits & 2 != 0, bits & 4 != 0, bits & 8 != 0)
    }
}

#[cfg(target_arch = "x86_64")]
pub(super) use avx512::{F32x8, F32x16};

/// Sixteen and eight lanes of AVX-512 (the eight in 256-bit registers, with AVX-512VL's mask
/// registers). Only the AVX-512 copies of the query loops use these types, and those copies
/// run only on processors with the features (`isa::query_isa`); each method is inlined into
/// them, where the intrinsics compile to single instructions.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{LaneMask, Lanes};
    use std::arch::x86_64::*;
    use std::ops::{Add, BitAnd, BitAndAssign, BitOr, BitOrAssign, Div, Mul, Not, Sub};

    // SAFETY (every `unsafe` block the macro writes): these intrinsics need AVX-512F and VL,
    // which the processor has whenever these types are used; they only read and write their
    // arguments, and a masked load reads only the lanes of its mask (the caller of
    // `load_masked` guarantees those are readable).

    /// The arithmetic operators of a lane type, each one intrinsic.
    macro_rules! lane_ops {
        ($lanes:ident, $($trait:ident $method:ident $intrinsic:ident),*) => {$(
            impl $trait for $lanes {
                type Output = $lanes;
                #[inline(always)]
                fn $method(self, other: $lanes) -> $lanes {
                    $lanes(unsafe { $intrinsic(self.0, other.0) })
                }
            }
        )*};
    }

    /// The bitwise operators of a mask type, on its mask register.
    macro_rules! mask_ops {
        ($mask:ident, $($trait:ident $method:ident $op:tt),*) => {$(
            impl $trait for $mask {
                type Output = $mask;
                #[inline(always)]
                fn $method(self, other: $mask) -> $mask {
                    $mask(self.0 $op other.0)
                }
            }
        )*};
    }

    /// The compound assignments of a mask type.
    macro_rules! mask_assign_ops {
        ($mask:ident, $($trait:ident $method:ident $op:tt),*) => {$(
            impl $trait for $mask {
                #[inline(always)]
                fn $method(&mut self, other: $mask) {
                    self.0 $op other.0;
                }
            }
        )*};
    }

    /// One width: the float type and its mask type, their registers, and the intrinsics, which
    /// differ between the widths by their prefix only (except the absolute value).
    macro_rules! avx512_lanes {
        (
            $doc:literal, $lanes:ident, $mask_doc:literal, $mask:ident, $n:literal, $reg:ty, $kreg:ty, $bits:ty,
            add $add:ident, sub $sub:ident, mul $mul:ident, div $div:ident, set1 $set1:ident,
            loadu $loadu:ident, storeu $storeu:ident, min $min:ident, max $max:ident,
            blend $blend:ident, cmp $cmp:ident, maskz_loadu $maskz_loadu:ident,
            abs |$x:ident| $abs:expr
        ) => {
            #[doc = $doc]
            #[derive(Clone, Copy)]
            pub(in crate::kdtree) struct $lanes($reg);

            #[doc = $mask_doc]
            #[derive(Clone, Copy)]
            pub(in crate::kdtree) struct $mask($kreg);

            lane_ops!($lanes, Add add $add, Sub sub $sub, Mul mul $mul, Div div $div);

            impl Lanes<$n> for $lanes {
                type Mask = $mask;

                #[inline(always)]
                fn splat(x: f32) -> $lanes {
                    $lanes(unsafe { $set1(x) })
                }
                #[inline(always)]
                fn from_array(values: [f32; $n]) -> $lanes {
                    $lanes(unsafe { $loadu(values.as_ptr()) })
                }
                #[inline(always)]
                fn to_array(self) -> [f32; $n] {
                    let mut values = [0.0; $n];
                    unsafe { $storeu(values.as_mut_ptr(), self.0) };
                    values
                }
                #[inline(always)]
                fn abs(self) -> $lanes {
                    let $x = self.0;
                    $lanes(unsafe { $abs })
                }
                #[inline(always)]
                fn min(self, other: $lanes) -> $lanes {
                    // VMINPS returns its second operand when either is NaN, as MINPS does.
                    $lanes(unsafe { $min(self.0, other.0) })
                }
                #[inline(always)]
                fn max(self, other: $lanes) -> $lanes {
                    $lanes(unsafe { $max(self.0, other.0) })
                }
                #[inline(always)]
                fn select(mask: $mask, a: $lanes, b: $lanes) -> $lanes {
                    $lanes(unsafe { $blend(mask.0, b.0, a.0) })
                }
                #[inline(always)]
                fn cmplt(self, other: $lanes) -> $mask {
                    $mask(unsafe { $cmp::<_CMP_LT_OQ>(self.0, other.0) })
                }
                #[inline(always)]
                fn cmple(self, other: $lanes) -> $mask {
                    $mask(unsafe { $cmp::<_CMP_LE_OQ>(self.0, other.0) })
                }
                #[inline(always)]
                fn cmpgt(self, other: $lanes) -> $mask {
                    $mask(unsafe { $cmp::<_CMP_GT_OQ>(self.0, other.0) })
                }
                #[inline(always)]
                fn cmpge(self, other: $lanes) -> $mask {
                    $mask(unsafe { $cmp::<_CMP_GE_OQ>(self.0, other.0) })
                }
                #[inline(always)]
                fn cmpeq(self, other: $lanes) -> $mask {
                    $mask(unsafe { $cmp::<_CMP_EQ_OQ>(self.0, other.0) })
                }
                #[inline(always)]
                fn cmpne(self, other: $lanes) -> $mask {
                    // Unordered, like SSE's CMPNEQPS: true when either lane is NaN.
                    $mask(unsafe { $cmp::<_CMP_NEQ_UQ>(self.0, other.0) })
                }
                #[inline(always)]
                fn lanes_below(count: usize) -> $mask {
                    $mask(if count >= $n { <$bits>::MAX } else { (1 << count) - 1 })
                }
                #[inline(always)]
                unsafe fn load_masked(values: *const f32, mask: $mask) -> $lanes {
                    $lanes(unsafe { $maskz_loadu(mask.0, values) })
                }
            }

            mask_ops!($mask, BitAnd bitand &, BitOr bitor |);
            mask_assign_ops!($mask, BitAndAssign bitand_assign &=, BitOrAssign bitor_assign |=);
            impl Not for $mask {
                type Output = $mask;
                #[inline(always)]
                fn not(self) -> $mask {
                    $mask(!self.0)
                }
            }

            impl LaneMask for $mask {
                const NONE: $mask = $mask(0);
                const ALL: $mask = $mask(<$bits>::MAX);

                #[inline(always)]
                fn bits(self) -> u32 {
                    self.0 as u32
                }
                #[inline(always)]
                fn from_bits(bits: u32) -> $mask {
                    $mask(bits as $bits)
                }
            }
        };
    }

    avx512_lanes!(
        "Sixteen floats in a ZMM register.", F32x16, "Sixteen lane flags in a mask register.", Mask16, 16,
        __m512, __mmask16, u16,
        add _mm512_add_ps, sub _mm512_sub_ps, mul _mm512_mul_ps, div _mm512_div_ps, set1 _mm512_set1_ps,
        loadu _mm512_loadu_ps, storeu _mm512_storeu_ps, min _mm512_min_ps, max _mm512_max_ps,
        blend _mm512_mask_blend_ps, cmp _mm512_cmp_ps_mask, maskz_loadu _mm512_maskz_loadu_ps,
        abs |x| _mm512_abs_ps(x)
    );
    avx512_lanes!(
        "Eight floats in a YMM register.", F32x8, "Eight lane flags in a mask register.", Mask8, 8,
        __m256, __mmask8, u8,
        add _mm256_add_ps, sub _mm256_sub_ps, mul _mm256_mul_ps, div _mm256_div_ps, set1 _mm256_set1_ps,
        loadu _mm256_loadu_ps, storeu _mm256_storeu_ps, min _mm256_min_ps, max _mm256_max_ps,
        blend _mm256_mask_blend_ps, cmp _mm256_cmp_ps_mask, maskz_loadu _mm256_maskz_loadu_ps,
        // No 256-bit absolute value: clear the sign bit, as `_mm512_abs_ps` and glam's do.
        abs |x| _mm256_and_ps(x, _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX)))
    );
}

#[cfg(target_arch = "x86_64")]
pub(super) use avx2::F32x8Avx2;

/// Eight lanes of AVX2, for the AVX2 copies (`isa::query_isa`). AVX2 has no mask registers: a
/// mask is a vector whose lanes are all ones or all zeros, as comparisons give them.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{LaneMask, Lanes};
    use std::arch::x86_64::*;
    use std::ops::{Add, BitAnd, BitAndAssign, BitOr, BitOrAssign, Div, Mul, Not, Sub};

    // SAFETY (every `unsafe` block here): these intrinsics need AVX (a part of AVX2), which
    // the processor has whenever these types are used; they only read and write their
    // arguments, and a masked load reads only the lanes of its mask (the caller of
    // `load_masked` guarantees those are readable).

    /// Eight floats in a YMM register.
    #[derive(Clone, Copy)]
    pub(in crate::kdtree) struct F32x8Avx2(__m256);

    /// Eight lane flags, each lane all ones or all zeros.
    #[derive(Clone, Copy)]
    pub(in crate::kdtree) struct Mask8Avx2(__m256);

    macro_rules! ops {
        ($type:ident, $($trait:ident $method:ident $intrinsic:ident),*) => {$(
            impl $trait for $type {
                type Output = $type;
                #[inline(always)]
                fn $method(self, other: $type) -> $type {
                    $type(unsafe { $intrinsic(self.0, other.0) })
                }
            }
        )*};
    }
    ops!(F32x8Avx2, Add add _mm256_add_ps, Sub sub _mm256_sub_ps, Mul mul _mm256_mul_ps, Div div _mm256_div_ps);
    ops!(Mask8Avx2, BitAnd bitand _mm256_and_ps, BitOr bitor _mm256_or_ps);

    impl BitAndAssign for Mask8Avx2 {
        #[inline(always)]
        fn bitand_assign(&mut self, other: Mask8Avx2) {
            *self = *self & other;
        }
    }
    impl BitOrAssign for Mask8Avx2 {
        #[inline(always)]
        fn bitor_assign(&mut self, other: Mask8Avx2) {
            *self = *self | other;
        }
    }
    impl Not for Mask8Avx2 {
        type Output = Mask8Avx2;
        #[inline(always)]
        fn not(self) -> Mask8Avx2 {
            Mask8Avx2(unsafe { _mm256_xor_ps(self.0, _mm256_castsi256_ps(_mm256_set1_epi32(-1))) })
        }
    }

    impl LaneMask for Mask8Avx2 {
        // SAFETY: a `__m256` is 32 plain bytes; every bit pattern is a valid value.
        const NONE: Mask8Avx2 = Mask8Avx2(unsafe { std::mem::transmute::<[u32; 8], __m256>([0; 8]) });
        const ALL: Mask8Avx2 = Mask8Avx2(unsafe { std::mem::transmute::<[u32; 8], __m256>([u32::MAX; 8]) });

        #[inline(always)]
        fn bits(self) -> u32 {
            unsafe { _mm256_movemask_ps(self.0) as u32 }
        }
        #[inline(always)]
        fn from_bits(bits: u32) -> Mask8Avx2 {
            unsafe {
                let lane_bits = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
                let set = _mm256_and_si256(_mm256_set1_epi32(bits as i32), lane_bits);
                Mask8Avx2(_mm256_castsi256_ps(_mm256_cmpeq_epi32(set, lane_bits)))
            }
        }
    }

    impl Lanes<8> for F32x8Avx2 {
        type Mask = Mask8Avx2;

        #[inline(always)]
        fn splat(x: f32) -> F32x8Avx2 {
            F32x8Avx2(unsafe { _mm256_set1_ps(x) })
        }
        #[inline(always)]
        fn from_array(values: [f32; 8]) -> F32x8Avx2 {
            F32x8Avx2(unsafe { _mm256_loadu_ps(values.as_ptr()) })
        }
        #[inline(always)]
        fn to_array(self) -> [f32; 8] {
            let mut values = [0.0; 8];
            unsafe { _mm256_storeu_ps(values.as_mut_ptr(), self.0) };
            values
        }
        #[inline(always)]
        fn abs(self) -> F32x8Avx2 {
            // Clear the sign bit, as glam's `abs` does.
            F32x8Avx2(unsafe { _mm256_and_ps(self.0, _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX))) })
        }
        #[inline(always)]
        fn min(self, other: F32x8Avx2) -> F32x8Avx2 {
            // VMINPS returns its second operand when either is NaN, as MINPS does.
            F32x8Avx2(unsafe { _mm256_min_ps(self.0, other.0) })
        }
        #[inline(always)]
        fn max(self, other: F32x8Avx2) -> F32x8Avx2 {
            F32x8Avx2(unsafe { _mm256_max_ps(self.0, other.0) })
        }
        #[inline(always)]
        fn select(mask: Mask8Avx2, a: F32x8Avx2, b: F32x8Avx2) -> F32x8Avx2 {
            F32x8Avx2(unsafe { _mm256_blendv_ps(b.0, a.0, mask.0) })
        }
        #[inline(always)]
        fn cmplt(self, other: F32x8Avx2) -> Mask8Avx2 {
            Mask8Avx2(unsafe { _mm256_cmp_ps::<_CMP_LT_OQ>(self.0, other.0) })
        }
        #[inline(always)]
        fn cmple(self, other: F32x8Avx2) -> Mask8Avx2 {
            Mask8Avx2(unsafe { _mm256_cmp_ps::<_CMP_LE_OQ>(self.0, other.0) })
        }
        #[inline(always)]
        fn cmpgt(self, other: F32x8Avx2) -> Mask8Avx2 {
            Mask8Avx2(unsafe { _mm256_cmp_ps::<_CMP_GT_OQ>(self.0, other.0) })
        }
        #[inline(always)]
        fn cmpge(self, other: F32x8Avx2) -> Mask8Avx2 {
            Mask8Avx2(unsafe { _mm256_cmp_ps::<_CMP_GE_OQ>(self.0, other.0) })
        }
        #[inline(always)]
        fn cmpeq(self, other: F32x8Avx2) -> Mask8Avx2 {
            Mask8Avx2(unsafe { _mm256_cmp_ps::<_CMP_EQ_OQ>(self.0, other.0) })
        }
        #[inline(always)]
        fn cmpne(self, other: F32x8Avx2) -> Mask8Avx2 {
            // Unordered, like SSE's CMPNEQPS: true when either lane is NaN.
            Mask8Avx2(unsafe { _mm256_cmp_ps::<_CMP_NEQ_UQ>(self.0, other.0) })
        }
        #[inline(always)]
        fn lanes_below(count: usize) -> Mask8Avx2 {
            Mask8Avx2::from_bits(if count >= 8 { u32::MAX } else { (1 << count) - 1 })
        }
        #[inline(always)]
        unsafe fn load_masked(values: *const f32, mask: Mask8Avx2) -> F32x8Avx2 {
            F32x8Avx2(unsafe { _mm256_maskload_ps(values, _mm256_castps_si256(mask.0)) })
        }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Ordinary values and the ones where instruction sets could part: zeros of both signs,
    /// subnormals, infinities, NaN.
    fn value() -> impl Strategy<Value = f32> {
        prop_oneof![
            3 => -10.0f32..10.0,
            1 => prop::sample::select(vec![0.0, -0.0, 1e-45, -1e-40, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 1.0, -1.0]),
        ]
    }

    /// Every operation of the `N` lanes of `L` against [`Vec4`]'s on the same numbers, bit for
    /// bit, four lanes at a time.
    #[target_feature(enable = "avx512f,avx512vl")]
    fn compare<const N: usize, L: Lanes<N>>(a: [f32; N], b: [f32; N], select: u32) -> Result<(), TestCaseError> {
        // SAFETY: the caller has AVX-512F and VL.
        unsafe { compare_any::<N, L>(a, b, select) }
    }

    /// [`compare`]'s body, inlined into the function with the type's features.
    ///
    /// # Safety
    /// The processor must have the features of `L`.
    #[inline(always)]
    unsafe fn compare_any<const N: usize, L: Lanes<N>>(
        a: [f32; N],
        b: [f32; N],
        select: u32,
    ) -> Result<(), TestCaseError> {
        let (wa, wb) = (L::from_array(a), L::from_array(b));
        let mask = L::Mask::from_bits(select);
        let wide: [(&str, [f32; N]); 8] = [
            ("add", (wa + wb).to_array()),
            ("sub", (wa - wb).to_array()),
            ("mul", (wa * wb).to_array()),
            ("div", (wa / wb).to_array()),
            ("abs", wa.abs().to_array()),
            ("min", wa.min(wb).to_array()),
            ("max", wa.max(wb).to_array()),
            ("select", L::select(mask, wa, wb).to_array()),
        ];
        let flags = [wa.cmplt(wb), wa.cmple(wb), wa.cmpgt(wb), wa.cmpge(wb), wa.cmpeq(wb), wa.cmpne(wb)];
        for quarter in 0..N / 4 {
            let lanes = quarter * 4..quarter * 4 + 4;
            let (na, nb) = (Vec4::from_slice(&a[lanes.clone()]), Vec4::from_slice(&b[lanes.clone()]));
            let narrow_mask = BVec4A::from_bits(select >> lanes.start);
            let narrow: [[f32; 4]; 8] = [
                (na + nb).to_array(),
                (na - nb).to_array(),
                (na * nb).to_array(),
                (na / nb).to_array(),
                Lanes::abs(na).to_array(),
                Lanes::min(na, nb).to_array(),
                Lanes::max(na, nb).to_array(),
                Vec4::select(narrow_mask, na, nb).to_array(),
            ];
            for ((name, w), n) in wide.iter().zip(&narrow) {
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                prop_assert_eq!(bits(&w[lanes.clone()]), bits(n), "{} of {:?} and {:?}", name, na, nb);
            }
            let narrow_flags = [na.cmplt(nb), na.cmple(nb), na.cmpgt(nb), na.cmpge(nb), na.cmpeq(nb), na.cmpne(nb)];
            for (i, (w, n)) in flags.iter().zip(&narrow_flags).enumerate() {
                prop_assert_eq!((w.bits() >> lanes.start) & 0xf, n.bits(), "comparison {} of {:?} and {:?}", i, na, nb);
            }
        }
        Ok(())
    }

    /// [`compare`] for the AVX2 type, compiled with AVX2 alone.
    #[target_feature(enable = "avx2")]
    fn compare_avx2(a: [f32; 8], b: [f32; 8], select: u32) -> Result<(), TestCaseError> {
        // SAFETY: the caller has AVX2, which is all the type needs.
        unsafe { compare_any::<8, F32x8Avx2>(a, b, select) }
    }

    proptest! {
        #[test]
        fn eight_avx2_lanes_compute_what_four_lanes_do(
            a in prop::array::uniform8(value()),
            b in prop::array::uniform8(value()),
            select in any::<u8>(),
        ) {
            if is_x86_feature_detected!("avx2") {
                // SAFETY: the processor has AVX2.
                unsafe { compare_avx2(a, b, select as u32)? };
            }
        }

        #[test]
        fn sixteen_lanes_compute_what_four_lanes_do(
            a in prop::array::uniform16(value()),
            b in prop::array::uniform16(value()),
            select in any::<u16>(),
        ) {
            if is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512vl") {
                // SAFETY: the processor has AVX-512F and VL.
                unsafe { compare::<16, F32x16>(a, b, select as u32)? };
            }
        }

        #[test]
        fn eight_lanes_compute_what_four_lanes_do(
            a in prop::array::uniform8(value()),
            b in prop::array::uniform8(value()),
            select in any::<u8>(),
        ) {
            if is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512vl") {
                // SAFETY: the processor has AVX-512F and VL.
                unsafe { compare::<8, F32x8>(a, b, select as u32)? };
            }
        }
    }
}
