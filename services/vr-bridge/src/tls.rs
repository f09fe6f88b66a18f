//! HTTPS for a headset on the LAN: a certificate from files, or a self-signed one generated
//! once and kept (so that the exception the headset's browser stores stays valid).

use std::{
    path::{Path, PathBuf},
    sync::Arc,
};

use tokio_rustls::rustls::{
    self,
    pki_types::{CertificateDer, PrivateKeyDer, pem::PemObject},
};

use crate::{BridgeError, config::HttpsConfig};

/// Paths of the certificate and key in use, and whether they were generated just now.
#[derive(Debug, Clone, PartialEq)]
pub struct CertFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
    pub generated: bool,
}

/// The names a generated certificate covers.
#[must_use]
pub fn subject_names(extra: &[String]) -> Vec<String> {
    let mut names = vec!["localhost".to_owned(), "127.0.0.1".to_owned()];
    for n in extra {
        if !names.contains(n) {
            names.push(n.clone());
        }
    }
    names
}

/// Generates a self-signed certificate for `names` into `dir` (cert.pem, key.pem) unless a
/// pair is already there.
pub fn ensure_self_signed(dir: &Path, names: &[String]) -> Result<CertFiles, BridgeError> {
    let cert = dir.join("cert.pem");
    let key = dir.join("key.pem");
    if cert.exists() && key.exists() {
        return Ok(CertFiles { cert, key, generated: false });
    }
    let generated = rcgen::generate_simple_self_signed(names.to_vec())
        .map_err(|e| BridgeError::Tls(format!("generating a certificate: {e}")))?;
    std::fs::create_dir_all(dir).map_err(|e| BridgeError::Tls(format!("creating {}: {e}", dir.display())))?;
    let write = |path: &Path, text: String| {
        std::fs::write(path, text).map_err(|e| BridgeError::Tls(format!("writing {}: {e}", path.display())))
    };
    write(&key, generated.signing_key.serialize_pem())?;
    write(&cert, generated.cert.pem())?;
    Ok(CertFiles { cert, key, generated: true })
}

/// The certificate files this configuration uses (generating them if needed).
pub fn cert_files(cfg: &HttpsConfig) -> Result<CertFiles, BridgeError> {
    match (&cfg.cert, &cfg.key) {
        (Some(cert), Some(key)) => Ok(CertFiles { cert: cert.clone(), key: key.clone(), generated: false }),
        (None, None) => ensure_self_signed(&cfg.self_signed_dir, &subject_names(&cfg.hostnames)),
        _ => Err(BridgeError::Config("https: give both cert and key, or neither (self-signed)".into())),
    }
}

/// A rustls server configuration from PEM files.
pub fn server_config(files: &CertFiles) -> Result<Arc<rustls::ServerConfig>, BridgeError> {
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(&files.cert)
        .map_err(|e| BridgeError::Tls(format!("reading {}: {e}", files.cert.display())))?
        .collect::<Result<_, _>>()
        .map_err(|e| BridgeError::Tls(format!("parsing {}: {e}", files.cert.display())))?;
    if certs.is_empty() {
        return Err(BridgeError::Tls(format!("{} holds no certificate", files.cert.display())));
    }
    let key = PrivateKeyDer::from_pem_file(&files.key)
        .map_err(|e| BridgeError::Tls(format!("reading {}: {e}", files.key.display())))?;
    // ring, the provider zenoh's rustls already uses: one crypto library in the binary, and
    // no C toolchain for aws-lc. Post-quantum key exchange is not needed for a LAN page.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| BridgeError::Tls(e.to_string()))?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .map_err(|e| BridgeError::Tls(format!("certificate and key: {e}")))?;
    config.alpn_protocols = vec![b"h2".to_vec(), b"http/1.1".to_vec()];
    Ok(Arc::new(config))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generates_once_and_loads() {
        let dir = std::env::temp_dir().join(format!("vr-tls-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let names = subject_names(&["192.168.1.20".into(), "localhost".into()]);
        assert_eq!(names.len(), 3);
        let first = ensure_self_signed(&dir, &names).expect("generates");
        assert!(first.generated);
        let again = ensure_self_signed(&dir, &names).expect("reuses");
        assert!(!again.generated);
        server_config(&again).expect("loads");
        std::fs::write(&again.key, "garbage").expect("write");
        assert!(server_config(&again).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn half_a_pair_is_an_error() {
        let cfg = HttpsConfig { cert: Some("c.pem".into()), ..HttpsConfig::default() };
        assert!(matches!(cert_files(&cfg), Err(BridgeError::Config(_))));
    }
}
