//! max-gap LP (under construction)
