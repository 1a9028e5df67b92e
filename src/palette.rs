//! One colour per controller kind, for every front end: the dashboard, the
//! SVG figures and the Rerun viewer show a controller in the same colour.
//!
//! Each entry has two forms of the same hue: a named terminal colour (the
//! dashboard uses the 16 named colours only, so it reads the same in
//! 16-colour terminals, tmux and true-colour ones) and an RGB value for the
//! figures (on white) and Rerun (on dark grey), chosen to be legible on both.
//! `opt`, the reference, is neutral: white in the terminal, grey elsewhere.

use crate::controller::ControllerKind;

/// The named terminal colours the palette uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Named {
    Cyan,
    Yellow,
    LightMagenta,
    LightGreen,
    LightRed,
    LightBlue,
    Magenta,
    Green,
    LightYellow,
    Red,
    White,
}

/// A controller's colour in both forms.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Colour {
    /// For terminals.
    pub named: Named,
    /// For figures and Rerun.
    pub rgb: (u8, u8, u8),
}

/// The colour of controller `kind`.
pub fn colour(kind: ControllerKind) -> Colour {
    let (named, rgb) = match kind {
        ControllerKind::Init => (Named::Cyan, (23, 190, 207)),
        ControllerKind::Spline => (Named::Yellow, (219, 161, 0)),
        ControllerKind::SplineUt => (Named::LightMagenta, (227, 119, 194)),
        ControllerKind::SplineUtScaled => (Named::LightGreen, (44, 160, 44)),
        ControllerKind::Dp11 => (Named::LightRed, (214, 39, 40)),
        ControllerKind::Dp202 => (Named::LightBlue, (31, 119, 180)),
        ControllerKind::Static => (Named::Magenta, (148, 103, 189)),
        ControllerKind::Tree => (Named::Green, (0, 150, 110)),
        ControllerKind::Saa => (Named::LightYellow, (188, 189, 34)),
        ControllerKind::Moments => (Named::Red, (140, 86, 75)),
        ControllerKind::Opt => (Named::White, (110, 110, 110)),
    };
    Colour { named, rgb }
}

/// The RGB form of `kind`'s colour.
pub fn rgb(kind: ControllerKind) -> (u8, u8, u8) {
    colour(kind).rgb
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_controller_has_its_own_colour_in_both_forms() {
        let all = ControllerKind::ALL;
        for (i, a) in all.iter().enumerate() {
            for b in &all[i + 1..] {
                assert_ne!(colour(*a).named, colour(*b).named, "{a} and {b}");
                assert_ne!(colour(*a).rgb, colour(*b).rgb, "{a} and {b}");
            }
        }
    }

    #[test]
    fn the_rgb_form_is_legible_on_white_and_on_dark_grey() {
        // Relative luminance (sRGB, approximate): figures are drawn on white,
        // Rerun on a dark grey; neither extreme is allowed.
        for kind in ControllerKind::ALL {
            let (r, g, b) = rgb(kind);
            let l = (0.2126 * f64::from(r) + 0.7152 * f64::from(g) + 0.0722 * f64::from(b)) / 255.0;
            assert!((0.1..0.75).contains(&l), "{kind}: luminance {l:.2}");
        }
    }
}
