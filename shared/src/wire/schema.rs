//! The hash of the link's message schema, computed from the message types themselves.
//!
//! Every frame carries the protocol version and [`crate::wire::msg::SCHEMA`] (postcard-rpc
//! keys its messages with a hash of their schema for the same reason: a host and a controller
//! whose message layouts differ must find out by name, not by a decode error or, worse, by a
//! value read into the wrong field). The hash is not maintained by hand: each wire type is
//! declared through [`wire_type!`], which emits the type as written and a [`Schema`] impl
//! whose `HASH` folds (FNV-1a, 64 bits, `const`) the type's kind and name, then for every field
//! in declaration order its name and its type's own `HASH`, and for an enum every variant's name
//! and fields in order. So renaming, reordering, adding or removing a field or a variant, or
//! changing a field's type anywhere below a message changes the hash of every message above it
//! (`heapless::Vec` hashes its capacity too). Doc comments and derives are outside the hash: a
//! documentation change is not a protocol change.
//!
//! ```
//! use sapo_core::wire::schema::Schema;
//! sapo_core::wire_type! {
//!     /// Before.
//!     #[derive(serde::Serialize)]
//!     pub struct A { pub x: u32, pub y: f32 }
//! }
//! mod after {
//!     sapo_core::wire_type! { pub struct A { pub x: u32, pub y: u32 } }
//! }
//! assert_ne!(A::HASH, after::A::HASH);
//! ```

/// A type whose wire schema has a hash ([`wire_type!`] for the messages, below for the
/// primitives and containers they use).
pub trait Schema {
    /// FNV-1a 64 over the schema description (see the module docs).
    const HASH: u64;
}

/// The FNV-1a 64 offset basis.
pub const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// FNV-1a 64 of `bytes`, continuing from `h`.
pub const fn fnv(mut h: u64, bytes: &[u8]) -> u64 {
    let mut i = 0;
    while i < bytes.len() {
        h ^= bytes[i] as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
        i += 1;
    }
    h
}

/// `h` continued with the 8 little-endian bytes of `x` (a nested type's hash, a capacity).
pub const fn mix(h: u64, x: u64) -> u64 {
    fnv(h, &x.to_le_bytes())
}

macro_rules! leaf {
    ($($t:ty),*) => {
        $(impl Schema for $t {
            const HASH: u64 = fnv(OFFSET, stringify!($t).as_bytes());
        })*
    };
}
leaf!(u8, u16, u32, u64, f32, bool);

impl<T: Schema> Schema for Option<T> {
    const HASH: u64 = mix(fnv(OFFSET, b"Option"), T::HASH);
}

impl<T: Schema, const N: usize> Schema for heapless::Vec<T, N> {
    const HASH: u64 = mix(mix(fnv(OFFSET, b"Vec"), T::HASH), N as u64);
}

impl<A: Schema, B: Schema> Schema for (A, B) {
    const HASH: u64 = mix(mix(fnv(OFFSET, b"(,)"), A::HASH), B::HASH);
}

impl<A: Schema, B: Schema, C: Schema> Schema for (A, B, C) {
    const HASH: u64 = mix(mix(mix(fnv(OFFSET, b"(,,)"), A::HASH), B::HASH), C::HASH);
}

/// Declares a wire type (a struct with named public fields, a unit struct, or an enum of
/// unit, tuple and struct variants) as written, with its [`Schema`] impl (module docs).
#[macro_export]
macro_rules! wire_type {
    (
        $(#[$m:meta])*
        pub struct $name:ident {
            $($(#[$fm:meta])* pub $f:ident : $t:ty),* $(,)?
        }
    ) => {
        $(#[$m])*
        pub struct $name {
            $($(#[$fm])* pub $f: $t),*
        }
        impl $crate::wire::schema::Schema for $name {
            const HASH: u64 = {
                #[allow(unused_imports)]
                use $crate::wire::schema::{fnv, mix, Schema, OFFSET};
                let h = fnv(OFFSET, concat!("struct ", stringify!($name)).as_bytes());
                $(let h = mix(fnv(h, stringify!($f).as_bytes()), <$t as Schema>::HASH);)*
                h
            };
        }
    };
    (
        $(#[$m:meta])*
        pub struct $name:ident;
    ) => {
        $(#[$m])*
        pub struct $name;
        impl $crate::wire::schema::Schema for $name {
            const HASH: u64 = $crate::wire::schema::fnv(
                $crate::wire::schema::OFFSET,
                concat!("unit ", stringify!($name)).as_bytes(),
            );
        }
    };
    (
        $(#[$m:meta])*
        pub enum $name:ident {
            $(
                $(#[$vm:meta])*
                $v:ident
                $(( $($tt:ty),* $(,)? ))?
                $({ $($(#[$vfm:meta])* $vf:ident : $vt:ty),* $(,)? })?
                $(= $disc:expr)?
            ),* $(,)?
        }
    ) => {
        $(#[$m])*
        pub enum $name {
            $(
                $(#[$vm])*
                $v
                $(( $($tt),* ))?
                $({ $($(#[$vfm])* $vf: $vt),* })?
                $(= $disc)?
            ),*
        }
        impl $crate::wire::schema::Schema for $name {
            const HASH: u64 = {
                #[allow(unused_imports)]
                use $crate::wire::schema::{fnv, mix, Schema, OFFSET};
                let h = fnv(OFFSET, concat!("enum ", stringify!($name)).as_bytes());
                $(
                    let h = fnv(h, concat!("|", stringify!($v)).as_bytes());
                    $($(let h = mix(h, <$tt as Schema>::HASH);)*)?
                    $($(let h = mix(fnv(h, stringify!($vf).as_bytes()), <$vt as Schema>::HASH);)*)?
                )*
                h
            };
        }
    };
}

#[cfg(test)]
#[allow(dead_code)] // the test types exist for their hashes only
mod tests {
    use super::*;

    mod v1 {
        crate::wire_type! {
            /// A message.
            pub struct A { pub x: u32, pub y: f32 }
        }
        crate::wire_type! { pub enum E { P, Q(u8), R { a: u16 } } }
        crate::wire_type! { pub struct Top { pub a: A, pub e: E, pub v: heapless::Vec<f32, 4> } }
    }
    // Each of these differs from v1 in one place.
    mod renamed_field {
        crate::wire_type! { pub struct A { pub x: u32, pub z: f32 } }
    }
    mod retyped_field {
        crate::wire_type! { pub struct A { pub x: u32, pub y: u32 } }
    }
    mod reordered {
        crate::wire_type! { pub struct A { pub y: f32, pub x: u32 } }
    }
    mod added {
        crate::wire_type! { pub struct A { pub x: u32, pub y: f32, pub w: u8 } }
    }
    mod documented {
        crate::wire_type! {
            /// Other words, a derive: the same schema.
            #[derive(Clone)]
            pub struct A {
                /// The x.
                pub x: u32,
                pub y: f32,
            }
        }
    }
    mod variant {
        crate::wire_type! { pub enum E { P, Q(u16), R { a: u16 } } }
    }
    mod variant_order {
        crate::wire_type! { pub enum E { Q(u8), P, R { a: u16 } } }
    }
    mod nested {
        crate::wire_type! { pub struct A { pub x: u32, pub y: u32 } }
        crate::wire_type! { pub enum E { P, Q(u8), R { a: u16 } } }
        crate::wire_type! { pub struct Top { pub a: A, pub e: E, pub v: heapless::Vec<f32, 4> } }
    }
    mod capacity {
        crate::wire_type! { pub enum E { P, Q(u8), R { a: u16 } } }
        crate::wire_type! { pub struct A { pub x: u32, pub y: f32 } }
        crate::wire_type! { pub struct Top { pub a: A, pub e: E, pub v: heapless::Vec<f32, 5> } }
    }

    #[test]
    fn a_changed_type_changes_the_hash_and_docs_do_not() {
        let a = v1::A::HASH;
        for (what, h) in [
            ("renamed field", renamed_field::A::HASH),
            ("retyped field", retyped_field::A::HASH),
            ("reordered fields", reordered::A::HASH),
            ("added field", added::A::HASH),
        ] {
            assert_ne!(h, a, "{what}");
        }
        assert_eq!(documented::A::HASH, a);
        assert_ne!(variant::E::HASH, v1::E::HASH);
        assert_ne!(variant_order::E::HASH, v1::E::HASH);
        // A change two levels down reaches the top, as does a capacity.
        assert_ne!(nested::Top::HASH, v1::Top::HASH);
        assert_ne!(capacity::Top::HASH, v1::Top::HASH);
        assert_eq!(capacity::A::HASH, v1::A::HASH);
        // The hash is FNV-1a 64 (the reference vector of "a").
        assert_eq!(fnv(OFFSET, b"a"), 0xaf63_dc4c_8601_ec8c);
    }
}
