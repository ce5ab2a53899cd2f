//! Where an EcoFusion system lives: its namespace and the iceoryx2
//! configuration (shared-memory prefix and root directory) every process of
//! the system must agree on.

use crate::ClientError;
use ecofusion_types::ServiceNames;
use ecofusion_types::names::DEFAULT_NAMESPACE;
use iceoryx2::prelude::*;
use std::path::{Path as StdPath, PathBuf};

/// The concrete iceoryx2 service flavour every EcoFusion port uses
/// (inter-process, ports are `!Send`).
pub type Ipc = ipc::Service;

/// Environment variable naming the iceoryx2 shared-memory prefix
/// (`global.prefix`, default `iox2_`). Tests give each system its own so
/// systems run side by side and their `/dev/shm` files are easy to find.
pub const PREFIX_ENV: &str = "ECOFUSION_IOX_PREFIX";

/// Environment variable naming the iceoryx2 root directory (`global.root-path`,
/// default `/tmp/iceoryx2/`) where node and service descriptions live.
pub const ROOT_ENV: &str = "ECOFUSION_IOX_ROOT";

/// Environment variable naming the default namespace when `--namespace` is
/// not given.
pub const NAMESPACE_ENV: &str = "ECOFUSION_NAMESPACE";

/// The namespace and iceoryx2 configuration of one EcoFusion system.
///
/// Every process of a system must use equal values; child processes inherit
/// them through [`Transport::child_env`].
///
/// ```
/// use ecofusion_client::Transport;
/// use iceoryx2::prelude::SemanticString;
/// let t = Transport::new("demo").with_prefix("efdoc_").with_root("/tmp/efdoc-root");
/// assert_eq!(t.names().detections(), "demo/detections");
/// let cfg = t.iceoryx_config().unwrap();
/// assert_eq!(cfg.global.prefix.as_bytes(), b"efdoc_");
/// assert!(t.child_env().iter().any(|(k, v)| k == "ECOFUSION_IOX_PREFIX" && v == "efdoc_"));
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Transport {
    namespace: String,
    prefix: Option<String>,
    root: Option<PathBuf>,
}

impl Default for Transport {
    fn default() -> Self {
        Self::new(DEFAULT_NAMESPACE)
    }
}

impl Transport {
    /// A system under `namespace` with iceoryx2's default prefix and root.
    pub fn new(namespace: impl Into<String>) -> Self {
        Self { namespace: namespace.into(), prefix: None, root: None }
    }

    /// A system under `namespace` (or `$ECOFUSION_NAMESPACE`, or the default
    /// `ecofusion` when `None`), with prefix and root from
    /// `$ECOFUSION_IOX_PREFIX` / `$ECOFUSION_IOX_ROOT` when set.
    pub fn from_env(namespace: Option<&str>) -> Self {
        let ns = namespace
            .map(str::to_owned)
            .or_else(|| std::env::var(NAMESPACE_ENV).ok().filter(|s| !s.is_empty()))
            .unwrap_or_else(|| DEFAULT_NAMESPACE.to_owned());
        let mut t = Self::new(ns);
        if let Ok(p) = std::env::var(PREFIX_ENV)
            && !p.is_empty()
        {
            t.prefix = Some(p);
        }
        if let Ok(r) = std::env::var(ROOT_ENV)
            && !r.is_empty()
        {
            t.root = Some(PathBuf::from(r));
        }
        t
    }

    /// Uses `prefix` for every shared-memory file (letters, digits, `_`, `-`, `.`).
    pub fn with_prefix(mut self, prefix: impl Into<String>) -> Self {
        self.prefix = Some(prefix.into());
        self
    }

    /// Uses `root` as the iceoryx2 root directory (created on demand).
    pub fn with_root(mut self, root: impl Into<PathBuf>) -> Self {
        self.root = Some(root.into());
        self
    }

    /// The namespace.
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// The shared-memory prefix, if not iceoryx2's default.
    pub fn prefix(&self) -> Option<&str> {
        self.prefix.as_deref()
    }

    /// The root directory, if not iceoryx2's default.
    pub fn root(&self) -> Option<&StdPath> {
        self.root.as_deref()
    }

    /// The service names under the namespace.
    pub fn names(&self) -> ServiceNames {
        ServiceNames::new(self.namespace.clone())
    }

    /// The environment a child process needs to join this system
    /// (namespace, prefix, root).
    pub fn child_env(&self) -> Vec<(String, String)> {
        let mut v = vec![(NAMESPACE_ENV.to_owned(), self.namespace.clone())];
        if let Some(p) = &self.prefix {
            v.push((PREFIX_ENV.to_owned(), p.clone()));
        }
        if let Some(r) = &self.root {
            v.push((ROOT_ENV.to_owned(), r.display().to_string()));
        }
        v
    }

    /// The iceoryx2 configuration: the defaults with prefix and root replaced
    /// (no iceoryx2 config file is read, so every process agrees).
    pub fn iceoryx_config(&self) -> Result<Config, ClientError> {
        let mut cfg = Config::default();
        if let Some(p) = &self.prefix {
            let name = FileName::new(p.as_bytes()).map_err(|e| ClientError::InvalidName {
                what: "iceoryx2 prefix",
                value: p.clone(),
                reason: format!("{e:?}"),
            })?;
            cfg.global.prefix = name;
        }
        if let Some(r) = &self.root {
            let mut s = r.display().to_string();
            if !s.ends_with('/') {
                s.push('/');
            }
            let path = Path::new(s.as_bytes()).map_err(|e| ClientError::InvalidName {
                what: "iceoryx2 root path",
                value: s.clone(),
                reason: format!("{e:?}"),
            })?;
            cfg.global.set_root_path(&path);
        }
        Ok(cfg)
    }

    /// Creates a node named `name` with signal handling disabled (shutdown
    /// is the caller's `ctrlc` flag, never iceoryx2's handler).
    pub fn node(&self, name: &str) -> Result<Node<Ipc>, ClientError> {
        let cfg = self.iceoryx_config()?;
        let node_name = NodeName::new(name).map_err(|e| ClientError::InvalidName {
            what: "node name",
            value: name.to_owned(),
            reason: format!("{e:?}"),
        })?;
        NodeBuilder::new()
            .name(&node_name)
            .config(&cfg)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(crate::iox(format!("create node `{name}`")))
    }
}

/// Creates a WaitSet with signal handling disabled.
pub(crate) fn waitset() -> Result<WaitSet<Ipc>, ClientError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(crate::iox("create waitset"))
}

/// Parses a service name.
pub(crate) fn service_name(s: &str) -> Result<ServiceName, ClientError> {
    ServiceName::new(s).map_err(|e| ClientError::InvalidName {
        what: "service name",
        value: s.to_owned(),
        reason: format!("{e:?}"),
    })
}
