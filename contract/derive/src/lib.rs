//! `#[derive(Fields)]`: implements `rig_contract::fields::Fields` (and `FieldType`, so the struct
//! can be another message's field) for a struct with named fields. Field `i` (from 0, in
//! declaration order) is number `i + 1`; what each field is on the wire is its type's
//! `FieldType`, so this macro only lists the fields and reads no types.

use proc_macro::TokenStream;
use quote::quote;
use syn::{Data, DeriveInput, Fields, parse_macro_input};

#[proc_macro_derive(Fields)]
pub fn derive_fields(input: TokenStream) -> TokenStream {
    let input = parse_macro_input!(input as DeriveInput);
    match expand(&input) {
        Ok(tokens) => tokens.into(),
        Err(e) => e.to_compile_error().into(),
    }
}

fn expand(input: &DeriveInput) -> syn::Result<proc_macro2::TokenStream> {
    let name = &input.ident;
    let fields = match &input.data {
        Data::Struct(s) => match &s.fields {
            Fields::Named(named) => &named.named,
            _ => return Err(syn::Error::new_spanned(name, "#[derive(Fields)] needs a struct with named fields")),
        },
        _ => return Err(syn::Error::new_spanned(name, "#[derive(Fields)] needs a struct (a message layout)")),
    };
    if !input.generics.params.is_empty() {
        return Err(syn::Error::new_spanned(&input.generics, "#[derive(Fields)] takes no generic message"));
    }
    let f = quote!(::rig_contract::fields);
    let (mut decls, mut writes, mut reads) = (vec![], vec![], vec![]);
    for (i, field) in fields.iter().enumerate() {
        let ident = field.ident.as_ref().expect("named fields");
        let ty = &field.ty;
        let number = u32::try_from(i + 1).map_err(|_| syn::Error::new_spanned(ident, "too many fields"))?;
        let text = ident.to_string();
        decls.push(quote! {
            #f::Field { name: #text, kind: <#ty as #f::FieldType>::KIND, array: <#ty as #f::FieldType>::ARRAY }
        });
        writes.push(quote! { #f::FieldType::write(&self.#ident, #number, w); });
        reads.push(quote! { #ident: <#ty as #f::FieldType>::read(#number, #text, r)?, });
    }
    let text = name.to_string();
    Ok(quote! {
        impl #f::Fields for #name {
            const SCHEMA: #f::Schema = #f::Schema { name: #text, fields: &[#(#decls),*] };
            #[inline]
            fn write_fields<W: #f::FieldWriter>(&self, w: &mut W) {
                #(#writes)*
            }
            #[inline]
            fn read_fields<R: #f::FieldReader>(r: &mut R) -> ::core::result::Result<Self, R::Error> {
                ::core::result::Result::Ok(Self { #(#reads)* })
            }
        }
        impl #f::FieldType for #name {
            const KIND: #f::Kind = #f::Kind::Message(&<Self as #f::Fields>::SCHEMA);
            #[inline]
            fn write<W: #f::FieldWriter>(&self, number: u32, w: &mut W) {
                w.message(number, self)
            }
            #[inline]
            fn read<R: #f::FieldReader>(number: u32, name: &'static str, r: &mut R) -> ::core::result::Result<Self, R::Error> {
                r.message(number, name)
            }
        }
    })
}
