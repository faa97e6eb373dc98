//! The registry of contact laws: the model a pipeline names by words, one per
//! sub-model (after LAMMPS GRANULAR's `pair_style granular`: normal, damping,
//! tangential), and the law the engine runs for it.
//!
//! ```toml
//! [prepare.engine.contact]
//! normal = "hertz"                 # the only normal law
//! damping = "none"                 # or "tsuji", with restitution = e in (0, 1]
//! tangential = "mindlin_rescale"   # or "mindlin": no rescale on unloading
//! ```
//!
//! The friction coefficient is not part of the model: it belongs to the
//! scene, and a stage changes it (stage 1 of the preparation is
//! frictionless). mu = 0 runs the frictionless law, which does no tangential
//! or rotational work at all.
//!
//! In binary form (checkpoints and task keys) the model is the pair
//! (tangential variant, optional restitution) the engine parameters held
//! before the registry, so that every stored object stays valid: the only
//! normal law takes no bytes, and the damping word is read back from whether
//! a restitution is present. A second normal law will need a new format.

use super::{ContactHistory, ContactLaw, Frictionless, HertzMindlin, NormalDamping};
use super::{TangentialVariant, hertz};
use crate::error::PhysicsError;
use serde::de::Deserializer;
use serde::ser::{SerializeStruct, Serializer};
use serde::{Deserialize, Serialize};
use shearband_params::ParamError;

/// The normal law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NormalModel {
    /// Hertz: F_n = (4/3) E* sqrt(R*) delta^(3/2) (see [`super::normal`]).
    #[default]
    Hertz,
}

/// The normal dashpot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DampingModel {
    /// No dashpot: contacts are elastic (the quasi-static stages).
    #[default]
    None,
    /// Tsuji's dashpot -alpha sqrt(m* k_n) v_n, calibrated to `restitution`
    /// (see [`super::damping`]).
    Tsuji,
}

/// One contact model, by sub-model. Checked by [`ContactModel::validate`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ContactModel {
    pub normal: NormalModel,
    pub damping: DampingModel,
    /// Coefficient of restitution the Tsuji dashpot is calibrated to, in (0, 1];
    /// only with `damping = "tsuji"`.
    pub restitution: Option<f64>,
    pub tangential: TangentialVariant,
}

/// A law of the registry, with its constants: what the engine dispatches on
/// (once per pass, never per pair, by the crate's `with_law!`).
#[derive(Debug, Clone, Copy)]
pub enum Law {
    Frictionless(Frictionless),
    HertzMindlin(HertzMindlin),
}

/// Run `$body` with `$law` bound to the concrete law inside `$dispatch` (a
/// [`Law`]), so that the code in the body is compiled once per law and the
/// pair kernel stays specialised at compile time.
macro_rules! with_law {
    ($dispatch:expr, |$law:ident| $body:expr) => {
        match $dispatch {
            $crate::contact::Law::Frictionless($law) => $body,
            $crate::contact::Law::HertzMindlin($law) => $body,
        }
    };
}
pub(crate) use with_law;

/// The material constants a law needs, for one pair of identical materials.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawConstants {
    /// Effective Young's modulus E* (Pa).
    pub e_star: f64,
    /// Effective shear modulus G* (Pa).
    pub g_star: f64,
    /// Friction coefficient mu (0: the frictionless law).
    pub friction: f64,
}

impl ContactModel {
    /// Each word against what the registry has; keys relative to this table.
    pub fn validate(&self) -> Result<(), ParamError> {
        match (self.damping, self.restitution) {
            (DampingModel::None, Some(e)) => Err(ParamError::new(
                "restitution",
                e,
                "applies only to damping = \"tsuji\" (this model's damping is \"none\")",
            )),
            (DampingModel::Tsuji, None) => Err(ParamError::new(
                "damping",
                "tsuji",
                "needs restitution = e in (0, 1] beside it",
            )),
            (DampingModel::Tsuji, Some(e)) => {
                NormalDamping::from_restitution(e).map_err(|err| match err {
                    PhysicsError::InvalidParameter(p) => p,
                    other => ParamError::new("restitution", e, other.to_string()),
                })?;
                Ok(())
            }
            (DampingModel::None, None) => Ok(()),
        }
    }

    /// This model with Tsuji's dashpot calibrated to `restitution`, or with
    /// none for `None`.
    pub fn with_dashpot(self, restitution: Option<f64>) -> Self {
        let damping = match restitution {
            Some(_) => DampingModel::Tsuji,
            None => DampingModel::None,
        };
        Self {
            damping,
            restitution,
            ..self
        }
    }

    /// The calibrated dashpot, if the model has one.
    pub fn dashpot(&self) -> Result<Option<NormalDamping>, PhysicsError> {
        match self.damping {
            DampingModel::None => Ok(None),
            DampingModel::Tsuji => {
                let e = self.restitution.ok_or_else(|| {
                    ParamError::new("damping", "tsuji", "needs restitution = e in (0, 1]")
                })?;
                NormalDamping::from_restitution(e).map(Some)
            }
        }
    }

    /// The law for these constants, with an already calibrated dashpot
    /// (calibration solves an ODE, so callers keep it): the frictionless law
    /// when mu = 0, Hertz-Mindlin otherwise.
    pub fn law(&self, c: LawConstants, dashpot: Option<NormalDamping>) -> Law {
        let NormalModel::Hertz = self.normal;
        if c.friction > 0.0 {
            Law::HertzMindlin(HertzMindlin {
                e_star: c.e_star,
                g_star: c.g_star,
                friction: c.friction,
                damping: dashpot,
                variant: self.tangential,
            })
        } else {
            Law::Frictionless(Frictionless {
                e_star: c.e_star,
                damping: dashpot,
            })
        }
    }
}

impl Law {
    /// Whether the law has a tangential spring (and so torques and spins).
    pub fn frictional(&self) -> bool {
        with_law!(self, |law| law.frictional())
    }
}

/// The Hertz answers every law of the registry shares (one normal law).
pub(super) fn hertz_normal_stiffness(e_star: f64, r_star: f64, delta: f64) -> f64 {
    hertz(e_star, r_star, delta).stiffness
}

/// Elastic energy of a tangential spring of stiffness `k_t` holding `h`'s force (J).
pub(super) fn spring_energy(h: &ContactHistory, k_t: f64) -> f64 {
    h.tangential.norm_squared() / (2.0 * k_t)
}

// ---- serde: words in human-readable formats, the legacy pair in binary ----

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Words {
    #[serde(default = "hertz_word")]
    normal: String,
    #[serde(default)]
    damping: DampingModel,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    restitution: Option<f64>,
    #[serde(default)]
    tangential: TangentialVariant,
}

fn hertz_word() -> String {
    "hertz".into()
}

impl Serialize for ContactModel {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if s.is_human_readable() {
            Words {
                normal: hertz_word(),
                damping: self.damping,
                restitution: self.restitution,
                tangential: self.tangential,
            }
            .serialize(s)
        } else {
            // the fields EngineParams held before the registry, in their order
            let mut st = s.serialize_struct("ContactModel", 2)?;
            st.serialize_field("tangential", &self.tangential)?;
            st.serialize_field("restitution", &self.restitution)?;
            st.end()
        }
    }
}

impl<'de> Deserialize<'de> for ContactModel {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        if d.is_human_readable() {
            let w = Words::deserialize(d)?;
            if w.normal != "hertz" {
                return Err(serde::de::Error::custom(format!(
                    "unknown normal law {:?}: the registry has \"hertz\"",
                    w.normal
                )));
            }
            Ok(Self {
                normal: NormalModel::Hertz,
                damping: w.damping,
                restitution: w.restitution,
                tangential: w.tangential,
            })
        } else {
            #[derive(Deserialize)]
            struct Binary {
                tangential: TangentialVariant,
                restitution: Option<f64>,
            }
            let b = Binary::deserialize(d)?;
            Ok(Self {
                normal: NormalModel::Hertz,
                damping: if b.restitution.is_some() {
                    DampingModel::Tsuji
                } else {
                    DampingModel::None
                },
                restitution: b.restitution,
                tangential: b.tangential,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize)]
    struct Legacy {
        tangential: TangentialVariant,
        restitution: Option<f64>,
    }

    fn bincode_bytes<T: Serialize>(v: &T) -> Vec<u8> {
        bincode::serde::encode_to_vec(v, bincode::config::standard()).unwrap()
    }

    #[test]
    fn binary_form_is_the_legacy_pair_and_round_trips() {
        for (tangential, restitution) in [
            (TangentialVariant::Rescale, None),
            (TangentialVariant::Plain, Some(0.5)),
        ] {
            let model = ContactModel {
                damping: if restitution.is_some() {
                    DampingModel::Tsuji
                } else {
                    DampingModel::None
                },
                restitution,
                tangential,
                ..ContactModel::default()
            };
            let bytes = bincode_bytes(&model);
            assert_eq!(
                bytes,
                bincode_bytes(&Legacy {
                    tangential,
                    restitution
                })
            );
            let (back, _): (ContactModel, usize) =
                bincode::serde::decode_from_slice(&bytes, bincode::config::standard()).unwrap();
            assert_eq!(back, model);
        }
    }

    #[test]
    fn words_parse_and_bad_words_are_refused() {
        let m: ContactModel = toml::from_str(
            "normal = \"hertz\"\ndamping = \"tsuji\"\nrestitution = 0.7\ntangential = \"mindlin\"",
        )
        .unwrap();
        assert_eq!(m.damping, DampingModel::Tsuji);
        assert_eq!(m.tangential, TangentialVariant::Plain);
        m.validate().unwrap();
        let default: ContactModel = toml::from_str("").unwrap();
        assert_eq!(default, ContactModel::default());
        let json = serde_json::to_string(&default).unwrap();
        assert_eq!(
            json,
            r#"{"normal":"hertz","damping":"none","tangential":"mindlin_rescale"}"#
        );
        let e = toml::from_str::<ContactModel>("normal = \"hooke\"").unwrap_err();
        assert!(e.to_string().contains("\"hertz\""), "{e}");
        let e = toml::from_str::<ContactModel>("damping = \"viscoelastic\"").unwrap_err();
        assert!(e.to_string().contains("tsuji"), "{e}");
        let no_e: ContactModel = toml::from_str("damping = \"tsuji\"").unwrap();
        assert_eq!(no_e.validate().unwrap_err().key, "damping");
        let stray: ContactModel = toml::from_str("restitution = 0.5").unwrap();
        assert_eq!(stray.validate().unwrap_err().key, "restitution");
        let bad: ContactModel = toml::from_str("damping = \"tsuji\"\nrestitution = 1.5").unwrap();
        assert_eq!(bad.validate().unwrap_err().key, "restitution");
    }

    #[test]
    fn mu_zero_selects_the_frictionless_law() {
        let m = ContactModel::default();
        let c = LawConstants {
            e_star: 4e10,
            g_star: 2e10,
            friction: 0.0,
        };
        assert!(!m.law(c, None).frictional());
        let c = LawConstants { friction: 0.5, ..c };
        assert!(m.law(c, None).frictional());
    }
}
