//! Dotted-path edits of a scenario's TOML (`attitude.law.ch7.roll.k1`): what a sweep's axes and a
//! `controller` event's `set` both use, so the two read paths the same way.

/// Sets (or, with `None`, removes) the value at a dotted path, making tables on the way.
pub fn set_path(t: &mut toml::Table, path: &str, value: Option<toml::Value>) -> Result<(), String> {
    let segs: Vec<&str> = path.split('.').collect();
    if segs.iter().any(|s| s.is_empty()) {
        return Err(format!("`{path}` is not a dotted path"));
    }
    let mut cur = t;
    for (i, seg) in segs[..segs.len() - 1].iter().enumerate() {
        let entry = cur.entry(seg.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = entry
            .as_table_mut()
            .ok_or_else(|| format!("`{}` is not a table, so `{path}` cannot be set", segs[..=i].join(".")))?;
    }
    let last = segs[segs.len() - 1].to_string();
    match value {
        Some(v) => {
            cur.insert(last, v);
        }
        None => {
            cur.remove(&last);
        }
    }
    Ok(())
}

/// The value at a dotted path.
pub fn get_path<'a>(t: &'a toml::Table, path: &str) -> Option<&'a toml::Value> {
    let mut segs = path.split('.');
    let mut v = t.get(segs.next()?)?;
    for s in segs {
        v = v.as_table()?.get(s)?;
    }
    Some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_get_and_remove() {
        let mut t = toml::Table::new();
        set_path(&mut t, "a.b.c", Some(toml::Value::Integer(2))).unwrap();
        set_path(&mut t, "x.y", Some(toml::Value::Boolean(true))).unwrap();
        assert_eq!(get_path(&t, "a.b.c"), Some(&toml::Value::Integer(2)));
        assert_eq!(get_path(&t, "x.y"), Some(&toml::Value::Boolean(true)));
        set_path(&mut t, "a.b", None).unwrap();
        assert!(get_path(&t, "a.b").is_none());
        assert!(set_path(&mut t, "x.y.z", Some(toml::Value::Integer(1))).is_err());
        assert!(set_path(&mut t, "x..z", None).is_err());
    }
}
