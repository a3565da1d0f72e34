//! The registry of plug-in laws, one shape for both loops: a crate registers a law's constructor
//! under a name before the rig starts, a scenario's `[<loop>.law.plugin]` chooses it by that
//! name, and the loop builds it from the scenario's parameters, the nominal model and its period.
//!
//! Each loop instantiates one [`Registry`] for its own law trait (`attitude_ctl::plugin`,
//! `position_ctl::plugin`) and names the scenario field its errors point at.
//!
//! ```
//! use control_core::registry::{LawContext, Registry};
//!
//! trait Gain: Send {
//!     fn gain(&self) -> f64;
//! }
//! struct Fixed(f64);
//! impl Gain for Fixed {
//!     fn gain(&self) -> f64 {
//!         self.0
//!     }
//! }
//!
//! static LAWS: Registry<dyn Gain> = Registry::new("gain.law.plugin", "");
//! LAWS.register("fixed", |ctx: &LawContext| Ok(Box::new(Fixed(ctx.param_or("k", Some(2.0))?))));
//! assert_eq!(LAWS.registered(), ["fixed"]);
//! ```

use std::collections::BTreeMap;
use std::sync::RwLock;

use rig_contract::scenario::{NominalParams, PluginLaw};

/// What a law's constructor is given.
#[derive(Debug, Clone, Copy)]
pub struct LawContext<'a> {
    /// The scenario's `[<loop>.law.plugin]` (its `params` as written).
    pub law: &'a PluginLaw,
    /// The model the controllers assume (the thesis's when the scenario has none).
    pub nominal: &'a NominalParams,
    /// The sample time of the loop the law flies in, s.
    pub period_s: f64,
}

impl LawContext<'_> {
    /// A required number parameter (an integer is taken as a float).
    pub fn param(&self, name: &str) -> Result<f64, String> {
        self.law.number(name, None)
    }

    /// A number parameter with a default.
    pub fn param_or(&self, name: &str, default: Option<f64>) -> Result<f64, String> {
        self.law.number(name, default)
    }

    /// Parameters the law does not know: a typo should not silently leave a default in place.
    pub fn reject_unknown(&self, known: &[&str]) -> Result<(), String> {
        self.law.reject_unknown(known)
    }
}

/// A law's constructor: checks the parameters, returns the law (`L`, the loop's law trait) or
/// what is wrong with them.
pub type Factory<L> = fn(&LawContext) -> Result<Box<L>, String>;

/// The process-global registry of one loop's plug-in laws (`L`: that loop's law trait).
pub struct Registry<L: ?Sized + 'static> {
    /// The scenario table a plug-in law is chosen in (`attitude.law.plugin`): errors name it.
    field: &'static str,
    /// Appended to the "not registered" error: where to see how a plug-in crate is built.
    hint: &'static str,
    factories: RwLock<BTreeMap<String, Factory<L>>>,
}

impl<L: ?Sized + 'static> Registry<L> {
    /// An empty registry for the laws chosen in the scenario table `field`; `hint` ends the error
    /// for a name nobody registered.
    pub const fn new(field: &'static str, hint: &'static str) -> Self {
        Self { field, hint, factories: RwLock::new(BTreeMap::new()) }
    }

    /// Makes `factory` available under `name` (a later registration under the same name wins).
    pub fn register(&self, name: &str, factory: Factory<L>) {
        self.factories.write().unwrap_or_else(|e| e.into_inner()).insert(name.to_string(), factory);
    }

    /// Every registered name.
    pub fn registered(&self) -> Vec<String> {
        self.factories.read().unwrap_or_else(|e| e.into_inner()).keys().cloned().collect()
    }

    /// Builds the law `law` names, with the nominal model and the loop's period. The error names
    /// the field and what to do.
    pub fn build(&self, law: &PluginLaw, nominal: &NominalParams, period_s: f64) -> Result<Box<L>, String> {
        let factory = self.factories.read().unwrap_or_else(|e| e.into_inner()).get(&law.name).copied();
        let Some(factory) = factory else {
            let known = self.registered();
            return Err(format!(
                "{}.name: no law is registered as `{}` in this rig binary ({}); a plugin's crate registers \
                 it and runs the rig through rig_cli::main{}",
                self.field,
                law.name,
                if known.is_empty() { "none are".to_string() } else { format!("registered: {}", known.join(", ")) },
                self.hint
            ));
        };
        factory(&LawContext { law, nominal, period_s }).map_err(|e| format!("{} ({}): {e}", self.field, law.name))
    }
}
