//! Rig messages as bytes: the `#[repr(C)]` layouts themselves, so a payload crosses hosts
//! unchanged (same architecture and build on both sides, checked at connect by layout version and
//! message sizes).

/// A rig message whose bytes are its value: plain old data, no padding, no pointers.
///
/// # Safety
/// Implement only for `#[repr(C)]` types made of integers and floats (and arrays of them) with no
/// implicit padding (`rig_contract`'s layout test checks the sizes), for which every bit pattern of
/// the right length is a valid value.
pub unsafe trait Wire: Copy + std::fmt::Debug + 'static {
    /// The type name both sides must agree on.
    const NAME: &'static str;
}

// SAFETY: the catalogue's messages are plain old data without padding (`Message`'s contract).
unsafe impl<T: rig_contract::Message> Wire for T {
    const NAME: &'static str = T::TYPE_NAME;
}
// SAFETY: three u64s, `#[repr(C)]`.
unsafe impl Wire for crate::Ping {
    const NAME: &'static str = "Ping";
}

/// The message's bytes.
pub fn to_bytes<T: Wire>(m: &T) -> &[u8] {
    // SAFETY: `Wire` types are plain old data without padding.
    unsafe { std::slice::from_raw_parts((m as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

/// The message in `b`, if `b` has its size.
pub fn from_bytes<T: Wire>(b: &[u8]) -> Option<T> {
    (b.len() == std::mem::size_of::<T>())
        // SAFETY: the length matches and every bit pattern is a valid `Wire` value.
        .then(|| unsafe { std::ptr::read_unaligned(b.as_ptr().cast::<T>()) })
}

/// `(type name, size)` of every message type of the catalogue (what the bridges may carry).
pub fn layouts() -> Vec<(String, usize)> {
    rig_contract::topic::layouts().into_iter().map(|(name, size)| (name.to_string(), size)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_contract::msg::PlantState;

    #[test]
    fn a_message_survives_its_bytes() {
        let s =
            PlantState { step: 7, position_m: [1.0, -2.5, 10.0], cmd_seq: u64::MAX, flags: 3, ..Default::default() };
        let b = to_bytes(&s).to_vec();
        assert_eq!(b.len(), std::mem::size_of::<PlantState>());
        assert_eq!(from_bytes::<PlantState>(&b), Some(s));
        assert_eq!(from_bytes::<PlantState>(&b[1..]), None);
    }
}
