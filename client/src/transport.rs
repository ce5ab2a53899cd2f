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

/// Environment variable choosing [`SegmentAccess`]: `owner` (default) or
/// `iceoryx2`.
pub const ACCESS_ENV: &str = "ECOFUSION_IOX_ACCESS";

/// Who may open this system's shared memory (docs/trust.md).
///
/// iceoryx2 0.10 creates every data, dynamic and event-management segment
/// and every file under its root owner-only (0600 / 0400, folders 0750),
/// but each prefix's 16-byte `…node.<version>.global_mgmt` segment (the
/// node-id counter) at 0666, writable by every local user. With
/// [`SegmentAccess::Owner`] every process of the system, on creating its
/// node, checks that segment belongs to its own user and makes it 0600.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SegmentAccess {
    /// Owner-only, including the management segment (the default). A
    /// management segment of another user under this prefix is an error.
    #[default]
    Owner,
    /// Leave iceoryx2's modes as they are (the management segment stays
    /// 0666): for deployments where drivers run as other users, which
    /// iceoryx2 0.10 only supports with its `dev_permissions` feature
    /// (every segment 0666); see docs/trust.md.
    Iceoryx2,
}

impl std::str::FromStr for SegmentAccess {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "owner" => Ok(SegmentAccess::Owner),
            "iceoryx2" => Ok(SegmentAccess::Iceoryx2),
            _ => Err(format!("{ACCESS_ENV} must be `owner` or `iceoryx2`, got `{s}`")),
        }
    }
}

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
    access: SegmentAccess,
}

impl Default for Transport {
    fn default() -> Self {
        Self::new(DEFAULT_NAMESPACE)
    }
}

impl Transport {
    /// A system under `namespace` with iceoryx2's default prefix and root.
    pub fn new(namespace: impl Into<String>) -> Self {
        Self { namespace: namespace.into(), prefix: None, root: None, access: SegmentAccess::Owner }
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
        match std::env::var(ACCESS_ENV).ok().filter(|s| !s.is_empty()).map(|s| s.parse::<SegmentAccess>()) {
            Some(Ok(a)) => t.access = a,
            Some(Err(e)) => tracing::warn!("{e}; using `owner`"),
            None => {}
        }
        t
    }

    /// Uses `access` for the shared-memory files (default [`SegmentAccess::Owner`]).
    pub fn with_access(mut self, access: SegmentAccess) -> Self {
        self.access = access;
        self
    }

    /// Who may open the shared-memory files.
    pub fn access(&self) -> SegmentAccess {
        self.access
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
        if self.access == SegmentAccess::Iceoryx2 {
            v.push((ACCESS_ENV.to_owned(), "iceoryx2".to_owned()));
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
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&cfg)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(crate::iox(format!("create node `{name}`")))?;
        if self.access == SegmentAccess::Owner {
            restrict_management_segment(&cfg)?;
        }
        Ok(node)
    }

    /// The `/dev/shm` files of this system's prefix (every process of the
    /// system must be stopped for the list to be final).
    pub fn shm_files(&self) -> Vec<PathBuf> {
        let prefix = self.prefix.clone().unwrap_or_else(|| "iox2_".to_owned());
        std::fs::read_dir(SHM_DIR)
            .map(|d| {
                d.flatten().filter(|e| e.file_name().to_string_lossy().starts_with(&prefix)).map(|e| e.path()).collect()
            })
            .unwrap_or_default()
    }
}

const SHM_DIR: &str = "/dev/shm";

/// Makes the prefix's iceoryx2 management segment owner-only, after checking
/// that it belongs to this process's user. iceoryx2 creates it 0666 on
/// purpose (nodes of any user share its node-id counter); a system whose
/// processes all run as one user needs no one else to write it.
fn restrict_management_segment(cfg: &Config) -> Result<(), ClientError> {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let prefix = String::from_utf8_lossy(cfg.global.prefix.as_bytes()).into_owned();
    let suffix = String::from_utf8_lossy(cfg.global.node.global_mgmt_suffix.as_bytes()).into_owned();
    // SAFETY: geteuid has no preconditions and cannot fail.
    let me = unsafe { libc::geteuid() };
    let Ok(dir) = std::fs::read_dir(SHM_DIR) else { return Ok(()) };
    for e in dir.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !(name.starts_with(&prefix) && name.ends_with(&suffix)) {
            continue;
        }
        let path = e.path();
        let seg = |why: String| ClientError::Segment { path: path.clone(), why };
        let meta = std::fs::metadata(&path).map_err(|e| seg(e.to_string()))?;
        if meta.uid() != me {
            return Err(seg(format!(
                "belongs to uid {}, not this process's uid {me}: another user shares this iceoryx2 prefix; \
                 choose a prefix of your own ({PREFIX_ENV}) or, to share on purpose, {ACCESS_ENV}=iceoryx2",
                meta.uid()
            )));
        }
        if meta.mode() & 0o077 != 0 {
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).map_err(|e| seg(e.to_string()))?;
            tracing::debug!(path = %path.display(), "management segment made owner-only");
        }
    }
    Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn access_from_text() {
        assert_eq!("owner".parse::<SegmentAccess>(), Ok(SegmentAccess::Owner));
        assert_eq!("iceoryx2".parse::<SegmentAccess>(), Ok(SegmentAccess::Iceoryx2));
        assert!("world".parse::<SegmentAccess>().is_err());
        let t = Transport::new("x").with_access(SegmentAccess::Iceoryx2);
        assert!(t.child_env().iter().any(|(k, v)| k == ACCESS_ENV && v == "iceoryx2"));
        assert!(!Transport::new("x").child_env().iter().any(|(k, _)| k == ACCESS_ENV));
    }
}
