//! `mast certs`: the secured bus's certificate authority and one key and
//! certificate per service identity ([`mast_bus::acl::IDENTITIES`]), as PEM
//! files that `[bus.tls]` and `mast router --certs` read.
//!
//! Each certificate's common name is its identity, which is what the secure
//! router's access control grants rights to. Every certificate may serve and
//! connect (server and client auth), and names `localhost`, 127.0.0.1, ::1,
//! the identity itself (compose's service names) and any `--host` given, so
//! that a client checking the router's name finds it. A directory that
//! already holds a CA keeps it: certificates are (re)issued under it, so
//! those handed out before stay valid.

use mast_bus::acl::IDENTITIES;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use std::path::{Path, PathBuf};

/// `mast certs` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct CertsArgs {
    /// Directory to write `ca.pem`, `ca-key.pem` and `<identity>.pem`,
    /// `<identity>-key.pem` into (created if absent; a CA already there is kept).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Another host name or address the certificates are valid for
    /// (a router's public name), repeatable.
    #[arg(long = "host", value_name = "NAME")]
    pub hosts: Vec<String>,
    /// Days the service certificates are valid (the CA: ten times as long).
    #[arg(long, default_value_t = 365)]
    pub days: u32,
    /// Only these identities (default: every one).
    #[arg(long = "identity", value_name = "NAME")]
    pub identities: Vec<String>,
}

/// What [`make`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Made {
    /// The CA was made now (not found in the directory).
    pub new_ca: bool,
    /// The identities that got a certificate, in order.
    pub identities: Vec<String>,
}

/// Makes (or reuses) the CA in `args.out` and issues the certificates.
pub fn make(args: &CertsArgs) -> anyhow::Result<Made> {
    anyhow::ensure!(args.days > 0, "--days must be at least 1");
    let known: Vec<&str> = IDENTITIES.iter().map(|i| i.name).collect();
    for id in &args.identities {
        anyhow::ensure!(
            known.contains(&id.as_str()),
            "--identity {id}: unknown (known: {})",
            known.join(", ")
        );
    }
    std::fs::create_dir_all(&args.out)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", args.out.display()))?;
    let now = time::OffsetDateTime::now_utc();
    let days = time::Duration::days(i64::from(args.days));

    let (ca_cert_path, ca_key_path) = (args.out.join("ca.pem"), args.out.join("ca-key.pem"));
    let new_ca = !ca_cert_path.exists();
    let issuer = if new_ca {
        let key = KeyPair::generate()?;
        let mut params = CertificateParams::new(Vec::<String>::new())?;
        params
            .distinguished_name
            .push(DnType::CommonName, "mast bus CA");
        params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        params.not_before = now - time::Duration::minutes(5);
        params.not_after = now + days * 10;
        let cert = params.self_signed(&key)?;
        write(&ca_key_path, &key.serialize_pem(), true)?;
        write(&ca_cert_path, &cert.pem(), false)?;
        Issuer::new(params, key)
    } else {
        let read = |p: &Path| {
            std::fs::read_to_string(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
        };
        let key = KeyPair::from_pem(&read(&ca_key_path)?).map_err(|e| {
            anyhow::anyhow!(
                "{}: not a private key in PEM ({e}); the CA's key is needed to sign",
                ca_key_path.display()
            )
        })?;
        Issuer::from_ca_cert_pem(&read(&ca_cert_path)?, key).map_err(|e| {
            anyhow::anyhow!("{}: not a CA certificate ({e})", ca_cert_path.display())
        })?
    };

    let mut made = Vec::new();
    for identity in IDENTITIES {
        if !args.identities.is_empty() && !args.identities.iter().any(|i| i == identity.name) {
            continue;
        }
        let mut names = vec![
            "localhost".to_string(),
            "127.0.0.1".to_string(),
            "::1".to_string(),
            identity.name.to_string(),
        ];
        for h in &args.hosts {
            if !names.contains(h) {
                names.push(h.clone());
            }
        }
        let key = KeyPair::generate()?;
        let mut params = CertificateParams::new(names)
            .map_err(|e| anyhow::anyhow!("--host: not a DNS name or IP address ({e})"))?;
        params
            .distinguished_name
            .push(DnType::CommonName, identity.name);
        params.key_usages = vec![
            KeyUsagePurpose::DigitalSignature,
            KeyUsagePurpose::KeyEncipherment,
        ];
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        params.use_authority_key_identifier_extension = true;
        params.not_before = now - time::Duration::minutes(5);
        params.not_after = now + days;
        let cert = params.signed_by(&key, &issuer)?;
        write(
            &args.out.join(format!("{}-key.pem", identity.name)),
            &key.serialize_pem(),
            true,
        )?;
        write(
            &args.out.join(format!("{}.pem", identity.name)),
            &cert.pem(),
            false,
        )?;
        made.push(identity.name.to_string());
    }
    Ok(Made {
        new_ca,
        identities: made,
    })
}

/// Writes `text` to `path`; a secret (a private key) is readable by its
/// owner alone from the moment the file exists.
fn write(path: &Path, text: &str, secret: bool) -> anyhow::Result<()> {
    use std::io::Write;
    let mut opts = std::fs::OpenOptions::new();
    opts.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        opts.mode(if secret { 0o600 } else { 0o644 });
    }
    let mut f = opts
        .open(path)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    #[cfg(unix)]
    if secret {
        // `mode` only applies to a file created now; an older one keeps its
        // permissions unless they are narrowed here.
        use std::os::unix::fs::PermissionsExt;
        f.set_permissions(std::fs::Permissions::from_mode(0o600))?;
    }
    f.write_all(text.as_bytes())
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))
}

/// `mast certs`: makes the files and says what they are for.
pub fn main(args: &CertsArgs) -> anyhow::Result<()> {
    let made = make(args)?;
    let dir = args.out.display();
    if made.new_ca {
        println!("certs: new CA {dir}/ca.pem (its key {dir}/ca-key.pem signs identities: keep it offline)");
    } else {
        println!("certs: signed with the CA already in {dir}");
    }
    for id in &made.identities {
        println!("certs: {dir}/{id}.pem and {dir}/{id}-key.pem (common name {id})");
    }
    println!(
        "certs: router: mast router --certs {dir} --listen quic/0.0.0.0:7447; \
         a service: --set bus.tls.ca={dir}/ca.pem --set bus.tls.certificate={dir}/NAME.pem \
         --set bus.tls.private_key={dir}/NAME-key.pem --connect quic/HOST:7447 (docs/security.md)"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(out: &Path) -> CertsArgs {
        CertsArgs {
            out: out.to_path_buf(),
            hosts: vec!["bus.example.org".into(), "10.0.0.7".into()],
            days: 30,
            identities: vec![],
        }
    }

    #[test]
    fn every_identity_gets_a_certificate_named_for_it_under_one_ca() {
        let dir = tempfile::tempdir().unwrap();
        let made = make(&args(dir.path())).unwrap();
        assert!(made.new_ca);
        assert_eq!(made.identities.len(), IDENTITIES.len());
        let ca_pem = std::fs::read(dir.path().join("ca.pem")).unwrap();
        let (_, ca) = x509_parser::pem::parse_x509_pem(&ca_pem).unwrap();
        let ca = ca.parse_x509().unwrap();
        assert!(ca.is_ca());
        for id in IDENTITIES {
            let pem = std::fs::read(dir.path().join(format!("{}.pem", id.name))).unwrap();
            let (_, pem) = x509_parser::pem::parse_x509_pem(&pem).unwrap();
            let cert = pem.parse_x509().unwrap();
            let cn: Vec<&str> = cert
                .subject()
                .iter_common_name()
                .map(|c| c.as_str().unwrap())
                .collect();
            assert_eq!(cn, vec![id.name]);
            assert_eq!(cert.issuer(), ca.subject());
            cert.verify_signature(Some(ca.public_key()))
                .expect("signed by the CA");
            let sans = format!(
                "{:?}",
                cert.subject_alternative_name().unwrap().unwrap().value
            );
            for name in ["localhost", "bus.example.org", id.name] {
                assert!(sans.contains(name), "{} names {name}: {sans}", id.name);
            }
            let days = (cert.validity().not_after.timestamp()
                - cert.validity().not_before.timestamp())
                / 86400;
            assert_eq!(days, 30);
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt;
                let key = dir.path().join(format!("{}-key.pem", id.name));
                let mode = std::fs::metadata(&key).unwrap().permissions().mode() & 0o777;
                assert_eq!(mode, 0o600, "{} is the owner's alone", key.display());
            }
        }
    }

    #[test]
    fn a_second_run_keeps_the_ca_and_bad_arguments_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        make(&args(dir.path())).unwrap();
        let ca_before = std::fs::read(dir.path().join("ca.pem")).unwrap();
        let again = make(&CertsArgs {
            identities: vec!["policy".into()],
            ..args(dir.path())
        })
        .unwrap();
        assert!(!again.new_ca);
        assert_eq!(again.identities, vec!["policy".to_string()]);
        assert_eq!(std::fs::read(dir.path().join("ca.pem")).unwrap(), ca_before);
        let err = make(&CertsArgs {
            identities: vec!["intruder".into()],
            ..args(dir.path())
        })
        .unwrap_err()
        .to_string();
        assert!(err.contains("intruder") && err.contains("trainer"), "{err}");
        std::fs::write(dir.path().join("ca-key.pem"), "not a key").unwrap();
        let err = make(&args(dir.path())).unwrap_err().to_string();
        assert!(err.contains("ca-key.pem"), "{err}");
    }
}
