//! Every reply the test client reads is checked against `openapi/openapi.json`: the route and
//! method must document the status, and a JSON body must validate against the documented
//! schema. So each test of the service is also a test of its API description.

use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};

use serde_json::Value;

/// The document, parsed once per test binary.
fn document() -> &'static Value {
    static DOCUMENT: OnceLock<Value> = OnceLock::new();
    DOCUMENT.get_or_init(|| {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/openapi/openapi.json");
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    })
}

/// The documented path template `path` (without its query) matches, if any: literal segments
/// equal, `{name}` segments anything non-empty.
fn template(path: &str) -> Option<&'static str> {
    let path = path.split('?').next().unwrap_or(path);
    let segments: Vec<&str> = path.split('/').collect();
    let paths = document()["paths"].as_object()?;
    // A literal match wins over a parameter (none of the routes overlap today).
    let mut best: Option<(&'static str, usize)> = None;
    for template in paths.keys() {
        let parts: Vec<&str> = template.split('/').collect();
        if parts.len() != segments.len() {
            continue;
        }
        let mut literal = 0;
        let matches = parts.iter().zip(&segments).all(|(t, s)| {
            if t.starts_with('{') && t.ends_with('}') {
                !s.is_empty()
            } else {
                literal += 1;
                t == s
            }
        });
        if matches && best.is_none_or(|(_, l)| literal > l) {
            best = Some((template.as_str(), literal));
        }
    }
    best.map(|(t, _)| t)
}

/// Follows a local `$ref` (`#/a/b`) in the document.
fn resolve(value: &'static Value) -> &'static Value {
    match value.get("$ref").and_then(Value::as_str) {
        Some(reference) => {
            let pointer = reference.strip_prefix('#').expect("a local $ref");
            resolve(document().pointer(pointer).unwrap_or_else(|| {
                panic!("openapi.json: dangling $ref {reference}");
            }))
        }
        None => value,
    }
}

fn validator(key: String, schema: &Value) -> &'static jsonschema::Validator {
    static VALIDATORS: OnceLock<Mutex<HashMap<String, &'static jsonschema::Validator>>> =
        OnceLock::new();
    let mut cache = VALIDATORS.get_or_init(Default::default).lock().unwrap();
    cache.entry(key.clone()).or_insert_with(|| {
        // The schema with the document's components beside it, so `#/components/…` resolves.
        let mut root = schema.clone();
        if let Some(object) = root.as_object_mut() {
            object.insert("components".into(), document()["components"].clone());
        }
        let validator = jsonschema::draft202012::new(&root)
            .unwrap_or_else(|e| panic!("openapi.json: the schema of {key} does not compile: {e}"));
        Box::leak(Box::new(validator))
    })
}

/// Panics unless the reply of `method path` is what the document says that route answers.
/// Paths the document does not describe (the 404 fallback) are not checked.
pub fn check(method: &str, path: &str, status: u16, content_type: &str, body: &str) {
    let Some(template) = template(path) else {
        return;
    };
    let method = method.to_ascii_lowercase();
    let Some(operation) = document()["paths"][template].get(&method) else {
        // 405: the route exists, the method does not.
        return;
    };
    let responses = &operation["responses"];
    let response = responses
        .get(status.to_string())
        .or_else(|| responses.get("default"))
        .unwrap_or_else(|| {
            panic!("{method} {template}: status {status} is not documented; body {body}")
        });
    let response = resolve(response);
    let media = content_type.split(';').next().unwrap_or("").trim();
    let Some(content) = response.get("content").and_then(Value::as_object) else {
        assert!(
            body.is_empty(),
            "{method} {template} {status}: documented without a body, got {content_type} {body}"
        );
        return;
    };
    let Some(media_object) = content.get(media) else {
        panic!(
            "{method} {template} {status}: content type {media:?} is not documented (documented: {:?})",
            content.keys().collect::<Vec<_>>()
        );
    };
    if !media.ends_with("json") {
        return;
    }
    let Some(schema) = media_object.get("schema") else {
        return;
    };
    let value: Value = serde_json::from_str(body)
        .unwrap_or_else(|e| panic!("{method} {path} {status}: body is not JSON ({e}): {body}"));
    let key = format!("{method} {template} {status} {media}");
    let validator = validator(key.clone(), schema);
    let errors: Vec<String> = validator
        .iter_errors(&value)
        .take(5)
        .map(|e| {
            let mut text = format!("{e}");
            text.truncate(300);
            format!("{text} at {}", e.instance_path())
        })
        .collect();
    assert!(
        errors.is_empty(),
        "{key}: the reply does not match openapi.json:\n  {}\nbody: {}",
        errors.join("\n  "),
        &body[..body.len().min(2000)]
    );
}
