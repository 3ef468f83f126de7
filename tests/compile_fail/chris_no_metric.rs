gr::macros::constraint! {
    pub struct Kern;
    fields { K, A_ij, S_i, V^i }
    C_kij = chris_kij;
}

fn main() {}
