//! Where two saved configurations differ: loading a checkpoint or resuming a run through a config
//! other than the one saved beside it is refused with the first differing field named.

use serde_json::Value;

/// The first field (dotted path) where `want` and `found` differ, with both values (`(absent)`
/// where a side lacks it); top-level keys in `ignore` are not compared.
pub fn first_difference(
    want: &Value,
    found: &Value,
    ignore: &[&str],
) -> Option<(String, String, String)> {
    differ("", want, found, ignore)
}

fn differ(
    path: &str,
    want: &Value,
    found: &Value,
    ignore: &[&str],
) -> Option<(String, String, String)> {
    match (want, found) {
        (Value::Object(w), Value::Object(f)) => {
            let keys: std::collections::BTreeSet<&String> = w.keys().chain(f.keys()).collect();
            keys.into_iter()
                .filter(|k| !(path.is_empty() && ignore.contains(&k.as_str())))
                .find_map(|k| {
                    let p = if path.is_empty() {
                        k.clone()
                    } else {
                        format!("{path}.{k}")
                    };
                    match (w.get(k), f.get(k)) {
                        (Some(a), Some(b)) => differ(&p, a, b, &[]),
                        (a, b) => Some((p, show(a), show(b))),
                    }
                })
        }
        _ if want == found => None,
        _ => Some((path.to_string(), want.to_string(), found.to_string())),
    }
}

fn show(v: Option<&Value>) -> String {
    v.map_or_else(|| "(absent)".into(), ToString::to_string)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn the_first_differing_nested_field_is_named_and_ignored_keys_are_skipped() {
        let a = json!({"seed": 1, "net": {"hidden": 64, "layers": 2}});
        let b = json!({"seed": 2, "net": {"hidden": 32, "layers": 2}});
        assert_eq!(
            first_difference(&a, &b, &["seed"]),
            Some(("net.hidden".into(), "64".into(), "32".into()))
        );
        assert_eq!(
            first_difference(&a, &b, &[]).map(|d| d.0),
            Some("net.hidden".into()),
            "keys compare in order: net before seed"
        );
        let c = json!({"seed": 1, "net": {"hidden": 64}});
        assert_eq!(
            first_difference(&a, &c, &[]),
            Some(("net.layers".into(), "2".into(), "(absent)".into()))
        );
        assert_eq!(first_difference(&a, &a, &[]), None);
    }
}
